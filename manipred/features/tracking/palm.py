"""MediaPipe palm detection in numpy/OpenCV: the ``palm_detection_full.tflite`` model run by LiteRT, with the
pre- and post-processing of MediaPipe's ``palm_detection_cpu`` graph written out here: the frame letterboxed
into 192×192 RGB [0, 1]; 2016 SSD candidates (24×24 cells × 2 anchors at stride 8, 12×12 × 6 at stride 16,
anchor size 1), each a box and 7 keypoints relative to its anchor and one logit (clipped to ±100); MediaPipe's
*weighted* NMS. ``palm_roi`` is MediaPipe's ``palm_detection_detection_to_roi``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from manipred.features.tracking.tflite import load_interpreter

INPUT = 192


@dataclass
class Palm:
    """A detected palm: score in [0, 1], box (x0, y0, x1, y1) and 7 keypoints (7×2), frame pixels."""

    score: float
    box: np.ndarray
    keypoints: np.ndarray


@dataclass
class Roi:
    """A rotated rectangle in frame pixels: centre, width, height, rotation (radians, clockwise on screen)."""

    cx: float
    cy: float
    w: float
    h: float
    angle: float


def ssd_anchors() -> np.ndarray:
    """The 2016 anchor centres (x, y), normalised to [0, 1], in the model's output order."""
    out = []
    for stride, per_cell in ((8, 2), (16, 6)):
        n = INPUT // stride
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], 1)
        out.append(np.repeat(grid, per_cell, axis=0))
    return np.concatenate(out).astype(np.float32)


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    iw = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    ih = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = iw * ih
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
    union = area(box) + area(boxes) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(scores: np.ndarray, boxes: np.ndarray, kps: np.ndarray, iou: float) -> list[tuple]:
    """MediaPipe's weighted NMS: (score, box, keypoints) per cluster, best first."""
    order = np.argsort(-scores, kind="stable")
    scores, boxes, kps = scores[order], boxes[order], kps[order]
    alive = np.ones(len(scores), bool)
    out = []
    for i in range(len(scores)):
        if not alive[i]:
            continue
        idx = np.flatnonzero(alive)
        member = np.union1d(idx[_iou(boxes[i], boxes[idx]) > iou], [i])
        w = scores[member][:, None]
        out.append((float(scores[i]), (boxes[member] * w).sum(0) / w.sum(),
                    (kps[member] * w[:, :, None]).sum(0) / w.sum()))
        alive[member] = False
    return out


class PalmDetector:
    """``detector(frame_bgr)`` -> palms (``Palm``), best first. ``threads``: LiteRT CPU threads."""

    def __init__(self, model_path, min_score: float = 0.5, nms_iou: float = 0.3, threads: int = 1) -> None:
        self.min_score, self.nms_iou = float(min_score), float(nms_iou)
        self.interp = load_interpreter(model_path, threads)
        self.inp = self.interp.get_input_details()[0]["index"]
        outs = sorted(self.interp.get_output_details(), key=lambda d: int(d["shape"][-1]), reverse=True)
        self.out_reg, self.out_score = outs[0]["index"], outs[1]["index"]
        self.anchors = ssd_anchors()

    def letterbox(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """(1×192×192×3 float input, scale, x pad, y pad): frame pixel = (input pixel - pad) / scale."""
        h, w = frame_bgr.shape[:2]
        s = INPUT / max(h, w)
        nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
        small = cv2.resize(frame_bgr, (nw, nh), interpolation=cv2.INTER_AREA)
        px, py = (INPUT - nw) // 2, (INPUT - nh) // 2
        canvas = np.zeros((INPUT, INPUT, 3), np.uint8)
        canvas[py:py + nh, px:px + nw] = small
        x = cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB).astype(np.float32) * (1.0 / 255.0)
        return x[None], s, px, py

    def __call__(self, frame_bgr: np.ndarray) -> list[Palm]:
        x, s, px, py = self.letterbox(frame_bgr)
        self.interp.set_tensor(self.inp, x)
        self.interp.invoke()
        reg = self.interp.get_tensor(self.out_reg)[0]
        logit = np.clip(self.interp.get_tensor(self.out_score)[0, :, 0], -100.0, 100.0)
        score = 1.0 / (1.0 + np.exp(-logit))
        keep = np.flatnonzero(score >= self.min_score)
        if keep.size == 0:
            return []
        reg, score, anc = reg[keep], score[keep], self.anchors[keep]
        c = reg[:, :2] / INPUT + anc
        wh = reg[:, 2:4] / INPUT
        boxes = np.concatenate([c - wh / 2, c + wh / 2], 1)
        kps = reg[:, 4:18].reshape(-1, 7, 2) / INPUT + anc[:, None, :]
        palms = []
        for sc, box, kp in weighted_nms(score, boxes, kps, self.nms_iou):
            box = (box * INPUT - [px, py, px, py]) / s
            kp = (kp * INPUT - [px, py]) / s
            palms.append(Palm(sc, box.astype(np.float64), kp.astype(np.float64)))
        return palms


def normalize_angle(a: float) -> float:
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


def transform_roi(roi: Roi, scale: float, shift_y: float) -> Roi:
    """MediaPipe's RectTransformation (pixels): shift along the rotated y axis, square on the long side, scale."""
    dx = -roi.h * shift_y * math.sin(roi.angle)
    dy = roi.h * shift_y * math.cos(roi.angle)
    side = max(roi.w, roi.h) * scale
    return Roi(roi.cx + dx, roi.cy + dy, side, side, roi.angle)


def palm_roi(palm: Palm, scale: float = 2.6, shift_y: float = -0.5) -> Roi:
    """The landmark model's region for a palm: rotated so that wrist (keypoint 0) -> middle finger base (2) is
    vertical, shifted half its height toward the fingers, square, grown 2.6×."""
    (x0, y0), (x1, y1) = palm.keypoints[0], palm.keypoints[2]
    angle = normalize_angle(math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0))
    b = palm.box
    rect = Roi((b[0] + b[2]) / 2, (b[1] + b[3]) / 2, b[2] - b[0], b[3] - b[1], angle)
    return transform_roi(rect, scale, shift_y)
