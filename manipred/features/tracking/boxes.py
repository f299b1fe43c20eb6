"""The ``boxes`` tracker: the dataset's own per-frame hand boxes (manifest column ``boxes``). Frames with no hand
(a NaN hint row) hold the last box (``base.held_box``); no interpolation, so frame t never depends on later rows.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from manipred.core.errors import ConfigError, DataError
from manipred.core.registry import register
from manipred.features.tracking.base import Tracker, held_box


@register("tracker", "boxes")
class BoxesTracker(Tracker):
    """Returns the box file's box for each frame (the hint), holding the last over frames with no hand."""

    name = "boxes"

    def __init__(self, hold_frames: int = 10) -> None:
        if int(hold_frames) < 0:
            raise ConfigError(f"tracker 'boxes': hold_frames must be >= 0, got {hold_frames!r}")
        self.hold_frames = int(hold_frames)
        self.reset()

    def reset(self) -> None:
        self.last: np.ndarray | None = None
        self.missing = 0
        self.hand_visible = False

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        if hint is None:
            raise DataError("tracker 'boxes' needs box files: the manifest row has no 'boxes' "
                            "(add a boxes column or use tracker 'camshift')")
        box = np.asarray(hint, dtype=np.float64).reshape(-1)[:4]
        if box.shape[0] != 4 or np.isinf(box).any() or (np.isnan(box).any() and not np.isnan(box).all()):
            raise DataError(f"tracker 'boxes': hint box {hint!r} is not 4 finite numbers (x0, y0, x1, y1) "
                            f"nor a NaN row (no hand)")
        if np.isfinite(box).all():
            self.last, self.missing, self.hand_visible = box.copy(), 0, True
            return box.copy()
        self.missing += 1
        box, self.hand_visible = held_box(self.last, self.missing, self.hold_frames, frame.shape)
        return box

    def cache_key(self) -> dict[str, Any]:
        key: dict[str, Any] = {"name": self.name}
        if self.hold_frames != 10:
            key["hold_frames"] = self.hold_frames
        return key
