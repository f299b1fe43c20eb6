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
    long_horiz = w >= h
    length, width = (w, h) if long_horiz else (h, w)
    thick = area / max(length, 1)  # mean thickness of the blob across its long axis
    if length < 2.0 * max(thick, 1.0):
        return None
    touches = {"left": x <= 1, "right": x + w >= W - 1, "top": y <= 1, "bottom": y + h >= H - 1}
    if long_horiz:
        if touches["left"] == touches["right"]:
            return None
        side = min(2.0 * thick, length)
        x0 = (x + w - side) if touches["left"] else x
        sl = blob[y:y + h, int(x0):int(x0 + side)]
        if not sl.any():
            return None
        cy = y + float(np.mean(np.nonzero(sl)[0]))
        return np.array([x0 + side / 2.0, cy]), np.array([side, side])
    if touches["top"] == touches["bottom"]:
        return None
    side = min(2.0 * thick, length)
    y0 = (y + h - side) if touches["top"] else y
    sl = blob[int(y0):int(y0 + side), x:x + w]
    if not sl.any():
        return None
    cx = x + float(np.mean(np.nonzero(sl)[1]))
    return np.array([cx, y0 + side / 2.0]), np.array([side, side])
