"""The tracker interface every registered tracker implements."""
from __future__ import annotations

from typing import Any

import numpy as np


class Tracker:
    """Follows the hand through a sequence, one frame at a time (causal: uses frames <= t only).

    ``reset()`` starts a new sequence. ``step(frame, hint=None)`` takes a BGR uint8 frame (H×W×3) and
    optionally a ground-truth/initial box ``hint`` (x0, y0, x1, y1; given for every frame by the dataset
    when it has box files, else None) and returns the hand box as a float array (x0, y0, x1, y1).
    ``cache_key()`` returns everything that changes the boxes.
    """

    name: str = "tracker"

    def reset(self) -> None:
        pass

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name}
