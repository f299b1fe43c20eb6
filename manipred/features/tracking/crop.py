"""The square patch around the hand box that the backbone sees: off-frame parts replicate the border pixels by
default (no artificial black edge for a CNN to respond to); a non-finite box (a box file's no-hand row) becomes
the trackers' centred start box (``base.centre_box``).
"""
from __future__ import annotations

import cv2
import numpy as np

from manipred.features.tracking.base import centre_box

_BORDERS = {"replicate": cv2.BORDER_REPLICATE, "constant": cv2.BORDER_CONSTANT}


def finite_box(box, frame_shape) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64).reshape(-1)[:4]
    return b if np.isfinite(b).all() else centre_box(frame_shape)


def crop_side(box, fixed: int | None = None, scale: float = 1.5, min_side: int = 16, frame_shape=None) -> int:
    """Side of the square crop in source pixels: ``fixed`` if given, else ``scale × max(box width, box height)``,
    at least ``min_side``. A non-finite box needs ``frame_shape``."""
    if fixed is not None:
        if int(fixed) < 1:
            raise ValueError(f"crop side must be >= 1, got {fixed}")
        return int(fixed)
    if frame_shape is not None:
        box = finite_box(box, frame_shape)
    elif not np.isfinite(np.asarray(box, dtype=np.float64).reshape(-1)[:4]).all():
        raise ValueError(f"crop_side: box {box!r} is not finite (pass frame_shape to use the centred default)")
    x0, y0, x1, y1 = (float(v) for v in box[:4])
    return max(int(min_side), int(round(scale * max(x1 - x0, y1 - y0))))


def crop_window(frame_shape, box, side: int) -> tuple[int, int, int, int]:
    """Integer (x0, y0, x1, y1) of the side×side square centred on the box centre, clamped into the frame (the
    square may extend off-frame, but always overlaps it)."""
    h, w = frame_shape[:2]
    bx0, by0, bx1, by1 = finite_box(box, frame_shape)
    cx = min(max((bx0 + bx1) / 2.0, 0.0), w - 1.0)
    cy = min(max((by0 + by1) / 2.0, 0.0), h - 1.0)
    x0 = int(np.floor(cx - side / 2.0 + 0.5))
    y0 = int(np.floor(cy - side / 2.0 + 0.5))
    return x0, y0, x0 + int(side), y0 + int(side)


def crop_patch(frame_bgr: np.ndarray, box, side: int, out_size: int, border: str = "replicate",
               value: int = 0) -> np.ndarray:
    """RGB uint8 out_size×out_size×3 patch: a ``side`` px square centred on ``box`` (x0, y0, x1, y1), padded
    (``border``: "replicate" or "constant" ``value``) and resized."""
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
        raise ValueError(f"expected an H×W×3 BGR frame, got shape {frame_bgr.shape}")
    side, out_size = int(side), int(out_size)
    if side < 1 or out_size < 1:
        raise ValueError(f"side and out_size must be >= 1, got {side}, {out_size}")
    if border not in _BORDERS:
        raise ValueError(f"border must be one of {sorted(_BORDERS)}, got {border!r}")
    h, w = frame_bgr.shape[:2]
    x0, y0, x1, y1 = crop_window(frame_bgr.shape, box, side)
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    patch = frame_bgr[iy0:iy1, ix0:ix1]
    top, bottom, left, right = iy0 - y0, y1 - iy1, ix0 - x0, x1 - ix1
    if top or bottom or left or right:
        patch = cv2.copyMakeBorder(patch, top, bottom, left, right, _BORDERS[border], value=(value,) * 3)
    if side != out_size:
        interp = cv2.INTER_AREA if side > out_size else cv2.INTER_LINEAR
        patch = cv2.resize(patch, (out_size, out_size), interpolation=interp)
    return cv2.cvtColor(patch, cv2.COLOR_BGR2RGB)
