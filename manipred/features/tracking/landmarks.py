"""MediaPipe hand landmarks in numpy/OpenCV: ``hand_landmark_full.tflite`` (LiteRT) on a rotated 224×224 crop,
as MediaPipe's ``hand_landmark_cpu`` graph does: 21 landmarks (x, y crop pixels, z), a hand-presence and a
handedness score, mapped back through the crop's rotation into frame pixels.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from manipred.features.tracking.palm import Roi, normalize_angle, transform_roi
from manipred.features.tracking.tflite import load_interpreter

INPUT = 224
ROI_JOINTS = np.array([0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18])  # the wrist, the fingers' bases and first joints


def roi_matrix(roi: Roi, size: int = INPUT) -> np.ndarray:
    """2×3 affine map crop pixel (u, v) -> frame pixel, for a ``size``×``size`` crop of ``roi``."""
    c, s = math.cos(roi.angle), math.sin(roi.angle)
    sx, sy = roi.w / size, roi.h / size
    a = np.array([[c * sx, -s * sy], [s * sx, c * sy]])
    t = np.array([roi.cx, roi.cy]) - a @ np.array([size / 2.0, size / 2.0])
    return np.concatenate([a, t[:, None]], 1)


def crop_roi(frame_bgr: np.ndarray, roi: Roi, size: int = INPUT) -> np.ndarray:
    """The ``size``×``size`` RGB float [0, 1] crop of ``roi`` (1×size×size×3)."""
    m = roi_matrix(roi, size)
    patch = cv2.warpAffine(frame_bgr, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
    return (cv2.cvtColor(patch, cv2.COLOR_BGR2RGB).astype(np.float32) * (1.0 / 255.0))[None]


class HandLandmarker:
    """``landmarker(frame_bgr, roi)`` -> (21×3 landmarks: x, y frame pixels and z, presence in [0, 1],
    right-hand probability in [0, 1])."""

    def __init__(self, model_path, threads: int = 1) -> None:
        self.interp = load_interpreter(model_path, threads)
        self.inp = self.interp.get_input_details()[0]["index"]
        by_name = {d["name"]: d["index"] for d in self.interp.get_output_details()}
        # outputs: Identity (screen landmarks 63), Identity_1 (presence), Identity_2 (handedness), Identity_3 (world)
        self.out_lm, self.out_pres, self.out_hand = by_name["Identity"], by_name["Identity_1"], by_name["Identity_2"]

    def __call__(self, frame_bgr: np.ndarray, roi: Roi) -> tuple[np.ndarray, float, float]:
        self.interp.set_tensor(self.inp, crop_roi(frame_bgr, roi))
        self.interp.invoke()
        raw = self.interp.get_tensor(self.out_lm).reshape(21, 3).astype(np.float64)
        pres = float(self.interp.get_tensor(self.out_pres).ravel()[0])  # the model ends in a sigmoid
        hand = float(self.interp.get_tensor(self.out_hand).ravel()[0])
        m = roi_matrix(roi)
        xy = raw[:, :2] @ m[:, :2].T + m[:, 2]
        z = raw[:, 2] * (roi.w / INPUT)
        return np.concatenate([xy, z[:, None]], 1), pres, hand


def landmarks_roi(landmarks: np.ndarray, scale: float = 2.0, shift_y: float = -0.1) -> Roi:
    """The next frame's region (MediaPipe's ``hand_landmark_landmarks_to_roi``): rotated so that wrist (0) -> the
    mean of the middle finger's base (9) and the index/ring bases' midpoint (5, 13) is vertical; the rotated
    bounding rectangle of ``ROI_JOINTS``, shifted 0.1 of its height toward the fingers, square, 2×."""
    p = landmarks[:, :2]
    x0, y0 = p[0]
    mid = (p[5] + p[13]) / 2
    x1, y1 = (mid + p[9]) / 2
    angle = normalize_angle(math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0))
    pts = p[ROI_JOINTS]
    centre = (pts.min(0) + pts.max(0)) / 2
    c, s = math.cos(-angle), math.sin(-angle)
    q = pts - centre
    proj = np.stack([q[:, 0] * c - q[:, 1] * s, q[:, 0] * s + q[:, 1] * c], 1)
    lo, hi = proj.min(0), proj.max(0)
    pc = (lo + hi) / 2
    c2, s2 = math.cos(angle), math.sin(angle)
    cx = pc[0] * c2 - pc[1] * s2 + centre[0]
    cy = pc[0] * s2 + pc[1] * c2 + centre[1]
    return transform_roi(Roi(cx, cy, hi[0] - lo[0], hi[1] - lo[1], angle), scale, shift_y)


def landmark_box(landmarks: np.ndarray, pad: float, frame_shape) -> np.ndarray:
    """The hand box: the 21 landmarks' bounding box grown by ``pad`` × its larger side on every side (the
    landmarks are joint centres; the skin reaches past them), clipped to the frame."""
    p = landmarks[:, :2]
    lo, hi = p.min(0), p.max(0)
    g = pad * float(max(hi - lo))
    h, w = frame_shape[:2]
    box = np.array([lo[0] - g, lo[1] - g, hi[0] + g, hi[1] + g])
    return np.clip(box, 0.0, [w - 1, h - 1, w - 1, h - 1])
