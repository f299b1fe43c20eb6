"""Hand-box files: the manifest's format, its tolerant reader, and conversion from other tools' formats.

The manifest's format: CSV with header ``x0,y0,x1,y1`` (pixel corners), one row per frame; optional columns
``visible`` (1/0, true/false; 0 is a frame without a box) and ``frame`` (0-based index of each row; frames not
listed have no box); other columns are ignored. A row with its four coordinates empty or ``nan`` has no box.
Other tools' files (``manipred import videos --boxes``) are ``xyxy``, ``xywh`` or ``cxcywh``, in pixels or
``normalised``: the box is the first four columns other than ``frame``/``visible``, the header is optional.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from manipred.core.errors import DataError
from manipred.core.io import write_text
from manipred.data.reads import is_number, read_text

COLS = ("x0", "y0", "x1", "y1")
BOX_FORMATS = ("xyxy", "xywh", "cxcywh")
_TRUE, _FALSE = {"1", "true", "yes", "1.0"}, {"0", "false", "no", "0.0"}


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, stripped cells) of the non-empty rows; an empty file is a ``DataError``."""
    f = io.StringIO(read_text(path, "box file does not exist"), newline="")
    rows = [(i, [c.strip() for c in r]) for i, r in enumerate(csv.reader(f), start=1) if r]
    if not rows:
        raise DataError(f"{path}: empty file")
    return rows


def _num(text: str, path: Path, line: int) -> float:
    if text == "" or text.lower() == "nan":
        return np.nan
    try:
        v = float(text)
    except ValueError:
        raise DataError(f"{path} line {line}: {text!r} is not a number") from None
    if not np.isfinite(v):
        raise DataError(f"{path} line {line}: infinite coordinate")
    return v


def _visible(text: str, path: Path, line: int) -> bool | None:
    t = text.lower()
    if t and t not in _TRUE | _FALSE:
        raise DataError(f"{path} line {line}: visible is {text!r}, expected 1/0 or true/false")
    return t in _TRUE if t else None


def _assemble(path: Path, header: list[str], body: list[tuple[int, list[str]]], box_idx: list[int],
              n_frames: int) -> np.ndarray:
    """Rows -> T × 4 raw box values (NaN = no box); checks counts, frame indices, partial rows."""
    frame_idx = header.index("frame") if "frame" in header else None
    vis_idx = header.index("visible") if "visible" in header else None
    need = max([*box_idx, frame_idx or 0, vis_idx or 0]) + 1
    out = np.full((n_frames, 4), np.nan)
    if frame_idx is None and len(body) != n_frames:
        raise DataError(f"{path}: {len(body)} box rows but n_frames={n_frames} (one row per frame, empty "
                        f"coordinates for frames without a box, or add a 'frame' column)")
    seen: set[int] = set()
    for k, (line, r) in enumerate(body):
        if len(r) < need:
            raise DataError(f"{path} line {line}: {len(r)} values, expected at least {need}")
        box = np.array([_num(r[j], path, line) for j in box_idx])
        vis = _visible(r[vis_idx], path, line) if vis_idx is not None else None
        if frame_idx is None:
            f = k
        else:
            fv = _num(r[frame_idx], path, line)
            if not np.isfinite(fv) or fv != int(fv) or not 0 <= fv < n_frames:
                raise DataError(f"{path} line {line}: frame {r[frame_idx]!r} is not a frame index in [0, {n_frames})")
            f = int(fv)
            if f in seen:
                raise DataError(f"{path} line {line}: frame {f} listed twice")
            seen.add(f)
        nan = np.isnan(box)
        if vis is False or nan.all():
            if vis is True:
                raise DataError(f"{path} line {line}: visible is 1 but the coordinates are empty")
            continue
        if nan.any():
            raise DataError(f"{path} line {line}: some coordinates empty, others not (leave all four empty, "
                            f"or set visible 0, for a frame without a box)")
        out[f] = box
    return out


def read_boxes_file(path: str | Path, n_frames: int) -> np.ndarray:
    """The manifest's box file (see the module docstring) as T × 4 float64, NaN rows = no box."""
    path = Path(path)
    rows = _rows(path)
    header = [h.lower() for h in rows[0][1]]
    if any(c not in header for c in COLS):
        raise DataError(f"{path}: header {rows[0][1]}, expected x0,y0,x1,y1 (pixels; optional visible, frame)")
    if len(rows) == 1:
        raise DataError(f"{path}: no data rows")
    boxes = _assemble(path, header, rows[1:], [header.index(c) for c in COLS], n_frames)
    return _check_corners(path, boxes, "corners x0,y0,x1,y1")


def _check_corners(path: Path, boxes: np.ndarray, expected: str) -> np.ndarray:
    ok = ~np.isnan(boxes).any(1)
    bad = np.nonzero(ok & ((boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])))[0]
    if bad.size:
        raise DataError(f"{path}: frame {int(bad[0])}: negative box width or height (expected {expected})")
    return boxes


def coverage(boxes: np.ndarray) -> float:
    """Fraction of frames that have a box."""
    return float((~np.isnan(boxes).any(1)).mean()) if len(boxes) else 0.0


def to_xyxy(raw: np.ndarray, fmt: str, normalised: bool, width: int, height: int) -> np.ndarray:
    """Convert T × 4 boxes in ``fmt`` (pixels, or fractions with ``normalised``) to pixel corners."""
    if fmt not in BOX_FORMATS:
        raise DataError(f"box format {fmt!r}: expected one of {', '.join(BOX_FORMATS)}")
    a = np.asarray(raw, dtype=np.float64).copy()
    if normalised:
        a *= np.array([width, height, width, height], dtype=np.float64)
    if fmt == "xywh":
        a[:, 2:] += a[:, :2]
    elif fmt == "cxcywh":
        c, half = a[:, :2].copy(), a[:, 2:] / 2
        a[:, :2], a[:, 2:] = c - half, c + half
    return a


def convert_box_file(src: str | Path, dst: str | Path, n_frames: int, fmt: str = "xyxy", normalised: bool = False,
                     width: int = 0, height: int = 0) -> float:
    """Read another tool's box file, write it in the manifest's format at ``dst``; returns the coverage."""
    src = Path(src)
    rows = _rows(src)
    first = rows[0][1]
    has_header = any(c and c.lower() != "nan" and not is_number(c) for c in first)
    header = [h.lower() for h in first] if has_header else []
    body = rows[1:] if has_header else rows
    if not body:
        raise DataError(f"{src}: no data rows")
    special = {header.index(k) for k in ("frame", "visible") if k in header}
    width_row = max(len(r) for _, r in body)
    box_idx = [j for j in range(max(width_row, len(header))) if j not in special][:4]
    if len(box_idx) < 4:
        raise DataError(f"{src}: needs 4 box columns ({fmt}), found {len(box_idx)}")
    raw = _assemble(src, header, body, box_idx, n_frames)
    if normalised and np.nanmax(np.abs(raw), initial=0.0) > 1.5:
        raise DataError(f"{src}: --box-normalised but coordinates go up to {np.nanmax(np.abs(raw)):.1f} "
                        f"(fractions of the frame expected; drop --box-normalised for pixels)")
    boxes = _check_corners(src, to_xyxy(raw, fmt, normalised, width, height), f"--box-format {fmt}")
    lines = [",,,,0" if np.isnan(b).any() else ",".join(f"{v:.2f}" for v in b) + ",1" for b in boxes]
    write_text(dst, "\n".join(["x0,y0,x1,y1,visible", *lines]) + "\n")
    return coverage(boxes)
