"""``manipred boxes --config CFG``: run the config's tracker over its dataset once, one box file per sequence
(``OUT/<seq_id>.csv``, default OUT ``<root>/boxes-<tracker>``), so that ``tracker: boxes`` reuses a slow tracker.
Rows are pixels ``x0,y0,x1,y1,visible``; a frame where the tracker has no hand has empty coordinates and
``visible`` 0. Existing files are kept (a rerun resumes) unless ``--overwrite``; ``--update-manifest`` points the
manifest's ``boxes`` column at them.
"""
from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

from manipred.apps.annotate.store import ensure_column, read_manifest, write_manifest
from manipred.core import registry
from manipred.core.errors import ConfigError, DataError
from manipred.core.io import safe_filename, write_text


def box_rows(boxes: np.ndarray, visible: np.ndarray) -> str:
    """The CSV text of a box file (see the module docstring)."""
    rows = (",".join(f"{x:.2f}" for x in b) + ",1" if v else ",,,,0" for b, v in zip(boxes, visible))
    return "\n".join(["x0,y0,x1,y1,visible", *rows]) + "\n"


def track_sequence(tracker, frames, n_frames: int, hints=None) -> tuple[np.ndarray, np.ndarray]:
    """(boxes n×4, hand visible n) of ``tracker`` over the first ``n_frames`` of ``frames``."""
    tracker.reset()
    boxes, visible = [], []
    for t, frame in enumerate(itertools.islice(frames, n_frames)):
        boxes.append(np.asarray(tracker.step(frame, None if hints is None else hints[t]), np.float64))
        visible.append(bool(getattr(tracker, "hand_visible", True)))
    return np.asarray(boxes).reshape(-1, 4), np.asarray(visible, bool)


def _update_manifest(root: Path, files: dict[str, Path]) -> None:
    header, rows, _ = read_manifest(root / "manifest.csv")
    sid, col = header.index("seq_id"), ensure_column(header, rows, "boxes")
    for r in rows:
        if r[sid] in files:
            r[col] = files[r[sid]].resolve().relative_to(root.resolve()).as_posix()
    write_manifest(root / "manifest.csv", header, rows)


def main(argv: list[str]) -> int:
    from manipred.training.parsing import config_parser
    from manipred.features.datamodule import SequenceDataModule
    from manipred.data.manifest import read_boxes
    from manipred.data.video import iter_frames

    p = config_parser("boxes", "Run the config's tracker over its dataset once and write one box file per "
                       "sequence, <root>/boxes-<tracker>/<seq_id>.csv.")
    p.add_argument("--out", default=None, help="output folder (default: <dataset root>/boxes-<tracker>)")
    p.add_argument("--overwrite", action="store_true", help="recompute files that exist")
    p.add_argument("--update-manifest", "--update_manifest", action="store_true",
                   help="set the manifest's boxes column to the written files")
    a = p.parse_args(argv)
    dm = SequenceDataModule(**a.data)
    ds = dm.load()
    tracker = registry.build("tracker", dm.tracker_spec)
    out = Path(a.out) if a.out else ds.root / f"boxes-{getattr(tracker, 'name', 'tracker')}"
    files, done, hidden = {}, 0, 0
    for rec in ds.records:
        if rec.video is None:
            raise DataError(f"{ds.root / 'manifest.csv'} row {rec.row}: no video for {rec.seq_id!r} "
                            f"(boxes need the frames)")
        path = out / f"{safe_filename(rec.seq_id)}.csv"
        files[rec.seq_id] = path
        if path.is_file() and not a.overwrite:
            continue
        hints = read_boxes(rec) if rec.boxes is not None else None
        boxes, visible = track_sequence(tracker, iter_frames(rec.video, fps=rec.fps), rec.n_frames, hints)
        if len(boxes) < rec.n_frames:
            raise DataError(f"{rec.video}: truncated at frame {len(boxes)} of {rec.n_frames} "
                            f"(manifest row {rec.row})")
        write_text(path, box_rows(boxes, visible))
        n_hidden = int((~visible).sum())
        done, hidden = done + 1, hidden + n_hidden
        print(f"  {rec.seq_id}: {len(boxes)} frames, {n_hidden} without a hand", file=sys.stderr)
    print(f"wrote {done} box files to {out} ({len(files) - done} kept); frames without a hand: {hidden}")
    if a.update_manifest:
        if not out.resolve().is_relative_to(ds.root.resolve()):
            raise ConfigError(f"--update-manifest: {out} is not inside the dataset root {ds.root}")
        _update_manifest(ds.root, files)
        print(f"updated {ds.root / 'manifest.csv'}: boxes column -> {out}")
    else:
        print(f"to use them: set the manifest's boxes column to {out.name}/<seq_id>.csv (or rerun with "
              f"--update-manifest) and data.tracker to boxes")
    return 0
