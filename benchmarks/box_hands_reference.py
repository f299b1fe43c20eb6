"""Regenerate tests/data/box_hands.csv, the reference hand boxes for tests/data/box.mp4 (see tests/data/NOTICE.md).

    python benchmarks/box_hands_reference.py [--out tests/data/box_hands.csv] [--sheets DIR]

A slower, different configuration than the ``mediapipe`` tracker: the palm detector runs on *every* frame
(score >= 0.2, no tracking from frame to frame), the landmark model on the palm's region, then once more on the
region those landmarks give; the box is the landmarks' box grown by 0.15 × its larger side (the tracker's
hand-box convention). A frame where no palm is found gets the box interpolated from its neighbours.
``--sheets`` writes contact sheets of every 10th frame with the box and a 50-px grid, for the eye check
described in tests/data/NOTICE.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from manipred.data.video import iter_frames
from manipred.core.io import write_text
from manipred.features.tracking.landmarks import HandLandmarker, landmark_box, landmarks_roi
from manipred.features.tracking.palm import PalmDetector, palm_roi
from manipred.features.tracking.tflite import LANDMARK_MODEL, PALM_MODEL

CLIP = Path(__file__).resolve().parents[1] / "tests" / "data" / "box.mp4"


def reference(frames) -> tuple[np.ndarray, np.ndarray]:
    det, lm = PalmDetector(PALM_MODEL, min_score=0.2), HandLandmarker(LANDMARK_MODEL)
    boxes = np.full((len(frames), 4), np.nan)
    for t, f in enumerate(frames):
        palms = det(f)
        if palms:
            first, _, _ = lm(f, palm_roi(palms[0]))
            second, _, _ = lm(f, landmarks_roi(first))
            boxes[t] = landmark_box(second, 0.15, f.shape)
    found = np.isfinite(boxes[:, 0])
    t = np.arange(len(frames))
    for j in range(4):
        boxes[~found, j] = np.interp(t[~found], t[found], boxes[found, j])
    return boxes, found


def sheets(frames, boxes, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    idx = list(range(0, len(frames), 10))
    for s in range(0, len(idx), 12):
        tiles = []
        for t in idx[s:s + 12]:
            f = frames[t].copy()
            for g in range(0, f.shape[1], 50):
                cv2.line(f, (g, 0), (g, f.shape[0]), (255, 255, 0), 1)
            for g in range(0, f.shape[0], 50):
                cv2.line(f, (0, g), (f.shape[1], g), (255, 255, 0), 1)
            x0, y0, x1, y1 = boxes[t].astype(int)
            cv2.rectangle(f, (x0, y0), (x1, y1), (0, 0, 255), 2)
            cv2.putText(f, str(t), (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
            tiles.append(f[:320, :480])
        while len(tiles) % 3:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.concatenate(tiles[i:i + 3], 1) for i in range(0, len(tiles), 3)]
        cv2.imwrite(str(out / f"box_hands_{s // 12}.png"), np.concatenate(rows, 0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(CLIP.parent / "box_hands.csv"))
    ap.add_argument("--sheets", default=None)
    a = ap.parse_args(argv)
    frames = list(iter_frames(CLIP))
    boxes, found = reference(frames)
    eye = np.arange(len(frames)) % 10 == 0
    lines = ["frame,x0,y0,x1,y1,visible,palm_found,eye_checked"]
    lines += [f"{t},{b[0]:.1f},{b[1]:.1f},{b[2]:.1f},{b[3]:.1f},1,{int(found[t])},{int(eye[t])}"
              for t, b in enumerate(boxes)]
    write_text(a.out, "\n".join(lines) + "\n")
    print(f"wrote {a.out}: {len(frames)} frames, palm found on {int(found.sum())}")
    if a.sheets:
        sheets(frames, boxes, Path(a.sheets))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
