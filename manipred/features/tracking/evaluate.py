"""How well a tracker follows ground-truth boxes: box IoU and a tracker's mean IoU over a clip."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from manipred.features.tracking.base import Tracker


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes (x0, y0, x1, y1); ``a`` and ``b`` are (..., 4) and broadcast."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area = lambda x: np.clip(x[..., 2] - x[..., 0], 0, None) * np.clip(x[..., 3] - x[..., 1], 0, None)  # noqa: E731
    union = area(a) + area(b) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def evaluate_iou(tracker: Tracker, frames: Sequence[np.ndarray] | np.ndarray, gt_boxes: np.ndarray,
                 hints: str = "none") -> tuple[float, np.ndarray]:
    """(mean IoU, per-frame IoU) of ``tracker``'s boxes over ``frames`` against ``gt_boxes`` (T×4). ``hints``:
    ``"none"``, ``"first"`` (the ground-truth box of frame 0 only) or ``"all"`` (every frame's)."""
    if hints not in ("none", "first", "all"):
        raise ValueError(f"hints must be 'none', 'first' or 'all', got {hints!r}")
    gt = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    if len(frames) != len(gt):
        raise ValueError(f"{len(frames)} frames but {len(gt)} ground-truth boxes")
    tracker.reset()
    out = np.empty_like(gt)
    for t, frame in enumerate(frames):
        hint = gt[t] if hints == "all" or (hints == "first" and t == 0) else None
        out[t] = tracker.step(frame, hint)
    per = box_iou(out, gt)
    return float(per.mean()) if len(per) else 0.0, per
