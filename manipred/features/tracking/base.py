"""The tracker interface every registered tracker implements."""
from __future__ import annotations

from typing import Any

import numpy as np


def centre_box(frame_shape, frac: float = 1 / 3) -> np.ndarray:
    """The box a tracker reports before it has seen any hand: a centred square, ``frac`` of the shorter side."""
    h, w = frame_shape[:2]
    s = min(h, w) * frac / 2.0
    return np.array([w / 2 - s, h / 2 - s, w / 2 + s, h / 2 + s])


def held_box(last: np.ndarray | None, missing: int, hold_frames: int, frame_shape) -> tuple[np.ndarray, bool]:
    """(box, hand_visible) on a frame with no hand, ``missing`` frames into the gap: the last box while the gap
    is at most ``hold_frames`` long (then still the last box, but not visible), the centred box before any."""
    if last is None:
        return centre_box(frame_shape), False
    return last.copy(), missing <= hold_frames


class Tracker:
    """Follows the hand through a sequence, one frame at a time (causal: uses frames <= t only).

    ``reset()`` starts a new sequence. ``step(frame, hint=None)`` takes a BGR uint8 frame (H×W×3) and the
    dataset's box ``hint`` (x0, y0, x1, y1; None without box files, a NaN row where the box file has no hand)
    and returns the hand box (x0, y0, x1, y1), always finite. After each step ``hand_visible`` says whether the
    box is on a hand; ``landmarks`` is 21×3 (x, y pixels, z) for trackers that find landmarks, else None.
    ``cache_key()`` returns everything that changes the boxes.
    """

    name: str = "tracker"
    hand_visible: bool = True
    landmarks: np.ndarray | None = None

    def reset(self) -> None:
        pass

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name}
