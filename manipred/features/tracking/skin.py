"""Skin colour: the pixel rule the camshift tracker starts and recovers from, and the hand end of an arm blob."""
from __future__ import annotations

import cv2
import numpy as np


def skin_mask(frame_bgr: np.ndarray, h_max: int = 25, h_wrap: int = 175, s_min: int = 20,
              s_max: int = 170, r_min: int = 95) -> np.ndarray:
    """uint8 mask (255 = skin) from the RGB rule of Kovac et al. and an HSV hue/saturation band.
    ``r_min`` is Kovac's R > 95 (G and B bounds 40 and 20 scale with it; lower it for dark or dim skin)."""
    b, g, r = (c.astype(np.int16) for c in cv2.split(frame_bgr))
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    rgb = (r > r_min) & (g > r_min * 40 // 95) & (b > r_min * 20 // 95) & (mx - mn > 15) & (r - g > 15) & (r > b)
    hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
    h, s = hsv[..., 0], hsv[..., 1]
    band = ((h <= h_max) | (h >= h_wrap)) & (s >= s_min) & (s <= s_max)
    return (rgb & band).astype(np.uint8) * 255


def hand_end(blob: np.ndarray, x: int, y: int, w: int, h: int, W: int, H: int,
             area: int) -> tuple[np.ndarray, np.ndarray] | None:
    """For an elongated blob touching the frame border (an arm), a square at the end away from it."""
    if w >= h:
        return _hand_end_along_x(blob, x, y, w, h, W, area)
    found = _hand_end_along_x(blob.T, y, x, h, w, H, area)  # a vertical arm: the same on the transposed blob
    return None if found is None else (found[0][::-1], found[1])


def _hand_end_along_x(blob: np.ndarray, x: int, y: int, w: int, h: int, W: int, area: int):
    thick = area / max(w, 1)  # mean thickness of the blob across its long axis
    if w < 2.0 * max(thick, 1.0):
        return None
    left, right = x <= 1, x + w >= W - 1
    if left == right:
        return None
    side = min(2.0 * thick, w)
    x0 = (x + w - side) if left else x
    sl = blob[y:y + h, int(x0):int(x0 + side)]
    if not sl.any():
        return None
    return np.array([x0 + side / 2.0, y + float(np.mean(np.nonzero(sl)[0]))]), np.array([side, side])
