"""The ``boxes`` tracker: the dataset's own per-frame hand boxes (manifest column ``boxes``)."""
from __future__ import annotations

from typing import Any

import numpy as np

from manipred.errors import DataError
from manipred.registry import register
from manipred.tracking.base import Tracker


@register("tracker", "boxes")
class BoxesTracker(Tracker):
    """Returns the box file's box for each frame (the hint); needs a manifest 'boxes' column."""

    name = "boxes"

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        if hint is None:
            raise DataError("tracker 'boxes' needs box files: the manifest row has no 'boxes' "
                            "(add a boxes column or use tracker 'camshift')")
        box = np.asarray(hint, dtype=np.float64).reshape(-1)[:4]
        if box.shape[0] != 4 or not np.isfinite(box).all():
            raise DataError(f"tracker 'boxes': hint box {hint!r} is not 4 finite numbers (x0, y0, x1, y1)")
        return box.copy()

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name}
