"""The ``mediapipe`` tracker: MediaPipe Hands' palm detector + 21-landmark model (the models shipped with
MediaPipe 0.10.21, Apache-2.0), run by LiteRT, with MediaPipe's tracking logic written out in numpy.
Causal; hints are not used.

While a hand is tracked, the landmark model's region comes from the previous frame's landmarks, as in MediaPipe;
the costlier palm detector runs on the first frame, after a loss (on the same frame), or every ``detect_every``
frames. A partly hidden hand scores low presence while its landmarks still sit on it, so a palm just detected
vouches for the landmarks in its region (see ``_landmarks``). With no hand the last box is held (``held_box``).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from manipred.core.errors import ConfigError
from manipred.core.registry import register
from manipred.features.tracking.base import Tracker, held_box
from manipred.features.tracking.evaluate import box_iou
from manipred.features.tracking.landmarks import HandLandmarker, landmark_box, landmarks_roi
from manipred.features.tracking.palm import PalmDetector, Roi, palm_roi
from manipred.features.tracking.tflite import LANDMARK_MODEL, PALM_MODEL


def _roi_box(r: Roi) -> np.ndarray:
    h = max(r.w, r.h) / 2
    return np.array([r.cx - h, r.cy - h, r.cx + h, r.cy + h])


@register("tracker", "mediapipe")
class MediaPipeHandsTracker(Tracker):
    """MediaPipe Hands (palm detection + 21 landmarks, LiteRT); exposes landmarks and hand_visible.

    detect_every=0: detect only when no hand is tracked. After each step: ``hand_present`` (found on this frame),
    ``hand_visible`` (found or held), ``presence`` (0 when the landmark model did not run), ``detected``."""

    name = "mediapipe"

    def __init__(self, min_detection: float = 0.5, min_presence: float = 0.5, detect_every: int = 0,
                 hold_frames: int = 10, pad: float = 0.15, vouch_frames: int = 2, threads: int = 1) -> None:
        for k, v in (("min_detection", min_detection), ("min_presence", min_presence)):
            if not 0.0 <= float(v) <= 1.0:
                raise ConfigError(f"tracker 'mediapipe': {k} must be in [0, 1], got {v!r}")
        for k, v in (("detect_every", detect_every), ("hold_frames", hold_frames), ("vouch_frames", vouch_frames)):
            if int(v) < 0:
                raise ConfigError(f"tracker 'mediapipe': {k} must be >= 0, got {v!r}")
        if float(pad) < 0:
            raise ConfigError(f"tracker 'mediapipe': pad must be >= 0, got {pad!r}")
        self.min_detection, self.min_presence = float(min_detection), float(min_presence)
        self.detect_every, self.hold_frames, self.pad = int(detect_every), int(hold_frames), float(pad)
        self.threads, self.vouch_frames = int(threads), int(vouch_frames)
        self.detector = PalmDetector(PALM_MODEL, min_score=self.min_detection, threads=self.threads)
        self.landmarker = HandLandmarker(LANDMARK_MODEL, threads=self.threads)
        self.reset()

    def reset(self) -> None:
        self.t = -1
        self.roi: Roi | None = None
        self.last_box: np.ndarray | None = None
        self.missing = 0
        self.landmarks: np.ndarray | None = None
        self.hand_present = self.hand_visible = self.detected = False
        self.presence = 0.0
        self.detections = 0
        self.credit = 0

    def _detect(self, frame: np.ndarray, near: Roi | None) -> Roi | None:
        self.detected = True
        self.detections += 1
        palms = self.detector(frame)
        if not palms:
            return None
        rois = [palm_roi(p) for p in palms]
        if near is None or len(rois) == 1:
            return rois[0]
        ious = box_iou(np.stack([_roi_box(r) for r in rois]), _roi_box(near)[None])
        return rois[int(np.argmax(ious))] if ious.max() > 0 else rois[0]

    def _landmarks(self, frame: np.ndarray, roi: Roi, vouched: bool = False) -> bool:
        """Landmarks in ``roi``; kept when the presence score passes, or when the palm detector has just found
        the hand there (``vouched``: a partly hidden hand scores low presence but its landmarks still sit on
        it), or -- for ``vouch_frames`` frames after such a detection -- when they stay on the last box
        (IoU >= 0.3); then the detector runs again."""
        lm, pres, _ = self.landmarker(frame, roi)
        self.presence = pres
        if pres >= self.min_presence:
            credit = 0
        elif vouched:
            credit = self.vouch_frames
        elif self.credit > 0 and self.last_box is not None \
                and float(box_iou(landmark_box(lm, self.pad, frame.shape), self.last_box)) >= 0.3:
            credit = self.credit - 1
        else:
            self.credit = 0
            return False
        self.landmarks, self.credit = lm, credit
        return True

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        self.t += 1
        self.landmarks, self.detected, self.presence = None, False, 0.0
        tracked = self.roi
        found = False
        if tracked is not None and not (self.detect_every and self.t % self.detect_every == 0):
            found = self._landmarks(frame, tracked)
        if not found:
            roi = self._detect(frame, tracked)
            if roi is not None:
                found = self._landmarks(frame, roi, vouched=True)
        self.hand_present = found
        if found:
            self.roi = landmarks_roi(self.landmarks)
            self.last_box = landmark_box(self.landmarks, self.pad, frame.shape)
            self.missing, self.hand_visible = 0, True
            return self.last_box.copy()
        self.roi = None
        self.missing += 1
        box, self.hand_visible = held_box(self.last_box, self.missing, self.hold_frames, frame.shape)
        return box

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, "min_detection": self.min_detection, "min_presence": self.min_presence,
                "detect_every": self.detect_every, "hold_frames": self.hold_frames, "pad": self.pad,
                "vouch_frames": self.vouch_frames,
                "models": "mediapipe-0.10.21 palm_detection_full+hand_landmark_full"}
