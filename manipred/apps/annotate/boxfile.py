"""Box files as the annotation page reads and writes them (the manifest's ``boxes`` column).

Read: a header naming ``x0,y0,x1,y1`` (pixel corners, any order and case), optionally ``visible`` (1/0,
true/false) and ``frame`` (0-based; frames not listed have no box); other columns are kept. A frame has no box
when a coordinate is empty or ``nan`` or ``visible`` is 0. Written: ``x0,y0,x1,y1,visible[,others]``, one row
per frame, empty coordinates and ``visible`` 0 without a box (the layout the dataset loader reads).
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from manipred.core.errors import DataError
from manipred.core.io import write_text

COLS = ("x0", "y0", "x1", "y1")
_FALSE = {"0", "0.0", "false", "no"}


def fmt_coord(x: float) -> str:
    return f"{round(float(x), 2):g}"


def _coord(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


class BoxFile:
    """Per-frame boxes (``None``: no box) and the extra columns' values per frame."""

    def __init__(self, n_frames: int, extra: list[str] | None = None) -> None:
        self.boxes: list[list[float] | None] = [None] * n_frames
        self.extra = list(extra or [])
        self.extra_values: list[list[str]] = [[""] * len(self.extra) for _ in range(n_frames)]

    @classmethod
    def read(cls, path: Path, n_frames: int) -> "BoxFile":
        """DataError (one line) when the file cannot be shown and edited as pixel corners."""
        try:
            with open(path, newline="") as f:
                rows = [[c.strip() for c in r] for r in csv.reader(f) if r]
        except (OSError, UnicodeDecodeError) as e:
            raise DataError(f"{path}: cannot read ({e})") from None
        if not rows:
            raise DataError(f"{path}: empty box file")
        header = [h.lower() for h in rows[0]]
        if any(c not in header for c in COLS):
            raise DataError(f"{path}: header {','.join(rows[0])}; the page edits pixel boxes "
                            f"x0,y0,x1,y1[,visible][,frame]")
        at = {c: header.index(c) for c in header}
        frame_col, vis_col = at.get("frame"), at.get("visible")
        extra = [h for h in header if h not in (*COLS, "visible", "frame")]
        out = cls(n_frames, extra)
        body = rows[1:]
        if frame_col is None and len(body) > n_frames:
            raise DataError(f"{path}: {len(body)} box rows but the sequence has {n_frames} frames")
        seen = set()
        for t, r in enumerate(body):
            r = r + [""] * (len(header) - len(r))
            if frame_col is not None:
                v = r[frame_col]
                if not v.isdigit() or int(v) >= n_frames or int(v) in seen:
                    raise DataError(f"{path} row {t + 1}: frame {v!r} is not a new frame index in [0, {n_frames})")
                t = int(v)
                seen.add(t)
            coords = [_coord(r[at[c]]) for c in COLS]
            hidden = vis_col is not None and r[vis_col].lower() in _FALSE
            out.boxes[t] = None if hidden or any(c is None for c in coords) else coords
            out.extra_values[t] = [r[at[c]] for c in extra]
        return out

    def write(self, path: Path) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([*COLS, "visible", *self.extra])
        for b, rest in zip(self.boxes, self.extra_values):
            w.writerow([*map(fmt_coord, b), "1", *rest] if b is not None else ["", "", "", "", "0", *rest])
        write_text(path, buf.getvalue())
