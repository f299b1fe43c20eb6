"""A contact sheet of a dataset: one row per class, frames before, at and after the touching point."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from manipred.data.manifest import load_dataset, read_boxes
from manipred.core.errors import ConfigError
from manipred.core.io import atomic_path


def preview(root: str | Path, out_png: str | Path, per_row: int = 5, cell_width: int = 160,
            boxes: bool = False, quantize: int = 0) -> Path:
    """Contact sheet: one row per object/action (subjects cycle over the rows), ``per_row`` frames each:
    before contact, at the touching point (marked "T") and after; frame numbers in the corner. ``boxes``
    draws the ground-truth hand box; ``quantize`` (e.g. 16) coarsens colours for a smaller PNG.
    Returns ``out_png``."""
    ds = load_dataset(root, check_files=False)
    subjects = sorted({r.subject for r in ds.records})
    size = ds.info.get("synth", {})
    rows = []
    per_row = max(2, int(per_row))
    for ci, name in enumerate(ds.class_names):
        recs = [r for r in ds.records if r.label == name]
        if not recs:
            continue
        rec = next((r for r in recs if r.subject == subjects[ci % len(subjects)]), recs[0])
        n, t = rec.n_frames, rec.touch_frame
        k_pre = (per_row - 1) // 2
        idx = [int(round(t * (j + 1) / (k_pre + 1) * 0.92)) for j in range(k_pre)] + [t]
        k_post = per_row - len(idx)
        idx += [int(round(t + (n - 1 - t) * (j + 1) / k_post)) for j in range(k_post)]
        cap = cv2.VideoCapture(str(rec.video))  # a missing or damaged video shows as black cells
        frames: dict[int, np.ndarray] = {}
        while len(frames) <= max(idx) and (fr := cap.read()[1]) is not None:
            frames[len(frames)] = fr
        cap.release()
        bx = read_boxes(rec) if boxes and rec.boxes is not None else None
        cells = []
        for j in idx:
            fr = frames.get(j)
            fr = np.zeros((size.get("height", 120), size.get("width", 160), 3), np.uint8) if fr is None else fr
            if bx is not None:
                x0, y0, x1, y1 = (int(v) for v in bx[j])
                cv2.rectangle(fr, (x0, y0), (x1, y1), (0, 255, 0), 1)
            h = int(round(fr.shape[0] * cell_width / fr.shape[1]))
            c = cv2.resize(fr, (cell_width, h), interpolation=cv2.INTER_AREA)
            if quantize > 1:
                c = cv2.GaussianBlur(c, (3, 3), 0)
            lab = f"{j}" + (" T" if j == t else "")
            cv2.putText(c, lab, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 2, cv2.LINE_AA)
            cv2.putText(c, lab, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            cells.append(c)
        row = np.concatenate([np.pad(c, ((1, 1), (1, 1), (0, 0)), constant_values=255) for c in cells], 1)
        label = np.full((16, row.shape[1], 3), 255, np.uint8)
        cv2.putText(label, f"{name}  ({rec.subject}, {rec.seq_id})", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, row], 0))
    if not rows:
        raise ConfigError(f"{root}: no sequences to preview")
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255)
                            for r in rows], 0)
    if quantize > 1:  # fewer colour levels: the sensor noise makes PNGs large
        sheet = (sheet // quantize) * quantize + quantize // 2
    out_png = Path(out_png)
    with atomic_path(out_png, suffix=".png") as tmp:
        ok, buf = cv2.imencode(".png", sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        tmp.write_bytes(buf.tobytes())
    return out_png
