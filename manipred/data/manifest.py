"""The on-disk dataset layout (schema 1) and its validation.

root/dataset.json   {"schema": 1, "name": ..., "actions": {object: [action, ...]},
                     "forces": {"unit": "newton" | "volt", "fingers": [...], "rate_hz": null | Hz,
                                "glove": {"v_in": 5.0, "c1": ..., "c2": ..., "mains_hz": 50}}}
root/manifest.csv   one row per sequence (columns in ``COLUMNS``; paths relative to root)
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manipred.core.contract import FINGERS, class_name
from manipred.core.errors import DataError
from manipred.core.io import write_json, write_text
from manipred.data import glove
from manipred.data.boxes import read_boxes_file
from manipred.data.reads import once, read_text

SCHEMA = 1
REQUIRED = ("seq_id", "subject", "object", "action", "n_frames")
OPTIONAL = ("touch_frame", "video", "features", "fps", "forces", "boxes", "split", "force_offset")
COLUMNS = REQUIRED + OPTIONAL
UNKNOWN_TOUCH = -1  # touch_frame of a sequence whose contact frame is not known (empty in manifest.csv)


@dataclass
class SequenceRecord:
    seq_id: str
    subject: str
    object: str
    action: str
    n_frames: int
    touch_frame: int = UNKNOWN_TOUCH  # -1: unknown (touch-aligned metrics leave the sequence out)
    video: Path | None = None
    features: Path | None = None
    fps: float = 30.0
    forces: Path | None = None
    boxes: Path | None = None
    split: str = ""
    force_offset: float = 0.0
    row: int = 0  # 1-based data row in manifest.csv, for error messages

    @property
    def has_touch(self) -> bool:
        return 0 <= self.touch_frame < self.n_frames

    @property
    def label(self) -> str:
        """Class name ``object/action`` (unique over the whole dataset)."""
        return class_name(self.object, self.action)


@dataclass
class Dataset:
    root: Path
    info: dict
    records: list[SequenceRecord] = field(default_factory=list)

    @property
    def class_names(self) -> list[str]:
        """All ``object/action`` classes in the declared order."""
        return [class_name(o, a) for o, acts in self.info["actions"].items() for a in acts]

    @property
    def objects(self) -> list[str]:
        return list(self.info["actions"])

    @property
    def force_info(self) -> dict:
        return dict(self.info.get("forces") or {})

    def unclassifiable(self, label_space: str = "object") -> str | None:
        """Why an action classifier cannot be trained or scored on this data (None if it can): with
        ``label_space`` 'object' each object chooses among its own actions, so each needs at least 2; with
        'all' the data needs 2 classes. A force-only model has no such need."""
        path = Path(self.root) / "dataset.json"
        if label_space == "object":
            few = {o: list(a) for o, a in self.info["actions"].items() if len(a) < 2}
            if few:
                o, acts = next(iter(few.items()))
                more = f" (and {len(few) - 1} more object(s))" if len(few) > 1 else ""
                return (f"{path}: object {o!r} declares {len(acts)} action(s) {acts}{more}; an action head needs "
                        f"at least 2 actions per object to choose from (or data.label_space 'all' with 2 classes "
                        f"in all); a force-only model (heads: {{force: force}}) can use this data")
        elif len(self.class_names) < 2:
            return (f"{path}: {len(self.class_names)} class(es) {self.class_names} in all; an action head needs at "
                    f"least 2 to choose from; a force-only model (heads: {{force: force}}) can use this data")
        return None


@dataclass
class Problems:
    """Collects every problem found, each a one-line message naming file, row and field."""

    items: list[str] = field(default_factory=list)

    def add(self, msg: str) -> None:
        self.items.append(msg)

    def raise_if_any(self) -> None:
        if self.items:
            more = f" (and {len(self.items) - 1} more problems; run 'manipred validate ROOT' to list them)" \
                if len(self.items) > 1 else ""
            raise DataError(self.items[0] + more)


def read_info(root: Path, problems: Problems) -> dict | None:
    path = root / "dataset.json"
    if not path.is_file():
        problems.add(f"{path}: missing (every dataset root needs dataset.json declaring its actions)")
        return None
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        problems.add(f"{path}: not valid JSON ({e})")
        return None
    if info.get("schema") != SCHEMA:
        problems.add(f"{path}: field 'schema' is {info.get('schema')!r}, expected {SCHEMA}")
    acts = info.get("actions")
    if not isinstance(acts, dict) or not acts or not all(isinstance(v, list) and v for v in acts.values()):
        problems.add(f"{path}: field 'actions' must map each object to a non-empty list of actions")
        return None
    forces = info.get("forces") or {}
    unit = forces.get("unit", "newton")
    if unit not in ("newton", "volt"):
        problems.add(f"{path}: field 'forces.unit' is {unit!r}, expected 'newton' or 'volt'")
    if unit == "volt":
        constants = forces.get("glove") or {}
        for k in ("v_in", "c1", "c2"):
            if not isinstance(constants.get(k), (int, float)):
                problems.add(f"{path}: field 'forces.glove.{k}' must be a number when forces.unit is 'volt'")
    return info


def _num(value: str, kind: type, where: str, problems: Problems) -> float | int | None:
    try:
        v = kind(value)
    except (TypeError, ValueError):
        problems.add(f"{where}: {value!r} is not {'an integer' if kind is int else 'a number'}")
        return None
    if isinstance(v, float) and not math.isfinite(v):
        problems.add(f"{where}: {value!r} is not finite")
        return None
    return v


def load_dataset(root: str | Path, check_files: bool = True, problems: Problems | None = None) -> Dataset:
    """Read and validate a dataset root. Raises ``DataError`` naming the first problem unless a
    ``problems`` collector is passed (then every problem is recorded and a best-effort Dataset returned)."""
    root = Path(root)
    own = problems is None
    problems = problems or Problems()
    info, records = None, []
    if not root.is_dir():
        problems.add(f"{root}: dataset root is not a directory")
    else:
        info = read_info(root, problems)
        records = read_manifest(root, info, problems, check_files)
    if own:
        problems.raise_if_any()
    return Dataset(root, info or {"actions": {}}, records)


def read_manifest(root: Path, info: dict | None, problems: Problems, check_files: bool) -> list[SequenceRecord]:
    path = root / "manifest.csv"
    if not path.is_file():
        problems.add(f"{path}: missing")
        return []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        missing = [c for c in REQUIRED if c not in header]
        unknown = [c for c in header if c not in COLUMNS]
        if missing:
            problems.add(f"{path}: missing column(s) {', '.join(missing)} (required: {', '.join(REQUIRED)})")
        if unknown:
            problems.add(f"{path}: unknown column(s) {', '.join(unknown)} (known: {', '.join(COLUMNS)})")
        if missing:
            return []
        if "video" not in header and "features" not in header:
            problems.add(f"{path}: needs a 'video' or a 'features' column")
            return []
        rows = list(reader)
    if not rows:
        problems.add(f"{path}: empty dataset (no rows)")
        return []
    declared = info["actions"] if info else None
    seen: dict[str, int] = {}
    records = []
    for i, row in enumerate(rows, start=1):
        where = f"{path} row {i}"
        rec = _parse_row(root, row, i, where, declared, problems)
        if rec is None:
            continue
        if rec.seq_id in seen:
            problems.add(f"{where} field seq_id: duplicate {rec.seq_id!r} (first at row {seen[rec.seq_id]})")
            continue
        seen[rec.seq_id] = i
        if check_files:
            _check_files(rec, where, info, problems)
        records.append(rec)
    return records


def _parse_row(root: Path, row: dict, i: int, where: str, declared: dict | None,
               problems: Problems) -> SequenceRecord | None:
    n_before = len(problems.items)
    vals = {k: (row.get(k) or "").strip() for k in COLUMNS}
    for k in ("seq_id", "subject", "object", "action"):
        if not vals[k]:
            problems.add(f"{where} field {k}: empty")
    n, touch, fps, offset = (_num(vals[k], kind, f"{where} field {k}", problems) if vals[k] or empty is None else empty
                             for k, kind, empty in (("n_frames", int, None), ("touch_frame", int, UNKNOWN_TOUCH),
                                                    ("fps", float, 30.0), ("force_offset", float, 0.0)))
    if n is not None and n <= 0:
        problems.add(f"{where} field n_frames: {n} (must be > 0)")
    if n is not None and touch is not None and vals["touch_frame"] and not (0 <= touch < n):
        problems.add(f"{where} field touch_frame: {touch} outside [0, n_frames={n}) (leave it empty if unknown)")
    if fps is not None and fps <= 0:
        problems.add(f"{where} field fps: {fps} (must be > 0)")
    if declared is not None and vals["object"] and vals["action"]:
        if vals["object"] not in declared:
            problems.add(f"{where} field object: {vals['object']!r} not in the declared objects "
                         f"({', '.join(declared)}) of dataset.json")
        elif vals["action"] not in declared[vals["object"]]:
            problems.add(f"{where} field action: {vals['action']!r} not among {vals['object']}'s declared actions "
                         f"({', '.join(declared[vals['object']])})")
    if not vals["video"] and not vals["features"]:
        problems.add(f"{where}: needs a video or a features path")
    if len(problems.items) > n_before:
        return None
    p = lambda k: (root / vals[k]) if vals[k] else None  # noqa: E731
    return SequenceRecord(seq_id=vals["seq_id"], subject=vals["subject"], object=vals["object"],
                          action=vals["action"], n_frames=n, touch_frame=touch, video=p("video"),
                          features=p("features"), fps=fps, forces=p("forces"), boxes=p("boxes"),
                          split=vals["split"], force_offset=offset, row=i)


def _check_files(rec: SequenceRecord, where: str, info: dict | None, problems: Problems) -> None:
    for k in ("video", "features", "forces", "boxes"):
        path = getattr(rec, k)
        if path is not None and not path.exists():
            problems.add(f"{where} field {k}: file {path} does not exist")
            setattr(rec, k, None)
    if rec.features is not None:
        bad = once("features", rec.features, rec.n_frames, lambda: _features_problem(rec))
        if bad:
            problems.add(bad)
    for path, read in ((rec.forces, lambda: read_forces(rec, info or {})), (rec.boxes, lambda: read_boxes(rec))):
        if path is not None:
            try:
                read()
            except DataError as e:
                problems.add(str(e))


def _features_problem(rec: SequenceRecord) -> str | None:
    try:
        arr = np.load(rec.features, mmap_mode="r")
    except (ValueError, OSError) as e:
        return f"{rec.features}: not a readable .npy ({e})"
    if arr.ndim != 2 or arr.shape[0] != rec.n_frames:
        return f"{rec.features}: shape {arr.shape}, expected (n_frames={rec.n_frames}, D)"
    if not np.isfinite(np.asarray(arr)).all():
        return f"{rec.features}: contains NaN or inf"
    return None


def _read_table(path: Path) -> tuple[list[str], np.ndarray]:
    rows = list(csv.reader(io.StringIO(read_text(path), newline="")))
    if not rows:
        raise DataError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=np.float64)
    except ValueError as e:
        raise DataError(f"{path}: non-numeric value ({e})") from None
    if data.size == 0:
        raise DataError(f"{path}: no data rows")
    if data.ndim != 2 or data.shape[1] != len(header):
        raise DataError(f"{path}: every row needs {len(header)} values ({', '.join(header)})")
    return header, data


def read_forces(rec: SequenceRecord, info: dict) -> np.ndarray:
    """Forces in newtons, one row per video frame (n_frames × 4, order ``FINGERS``); read once per unchanged file
    (``manipred.data.reads``).

    A ``time`` column (seconds, sensor clock) marks a log at the sensor's own rate: it is notch-filtered at
    that rate, then resampled onto frame times ``force_offset + i / fps``. Without it rows are frames.
    """
    extra = (rec.n_frames, rec.fps, rec.force_offset, json.dumps(info.get("forces"), sort_keys=True, default=str))
    return once("forces", rec.forces, extra, lambda: _read_forces(rec, info))


def _read_forces(rec: SequenceRecord, info: dict) -> np.ndarray:
    header, data = _read_table(rec.forces)
    missing = [c for c in FINGERS if c not in header]
    if missing:
        raise DataError(f"{rec.forces}: missing column(s) {', '.join(missing)} (expected {', '.join(FINGERS)}"
                        f"[, time])")
    values = data[:, [header.index(c) for c in FINGERS]]
    if not np.isfinite(values).all():
        r = int(np.argwhere(~np.isfinite(values))[0, 0]) + 2
        raise DataError(f"{rec.forces} line {r}: NaN or inf force value")
    finfo = info.get("forces") or {}
    times = data[:, header.index("time")] if "time" in header else None
    if times is not None and np.any(np.diff(times) <= 0):
        raise DataError(f"{rec.forces}: column time must be strictly increasing")
    if times is None and values.shape[0] != rec.n_frames:
        raise DataError(f"{rec.forces}: {values.shape[0]} force rows but n_frames={rec.n_frames} "
                        f"(add a 'time' column for a log at the sensor's own rate)")
    rate = (1.0 / np.median(np.diff(times))) if times is not None else rec.fps
    volt = finfo.get("unit", "newton") == "volt"
    if np.any(values < 0):
        r = int(np.argwhere(values < 0)[0, 0]) + 2
        want = f"0 <= Vout < Vin={finfo['glove']['v_in']}" if volt else "newtons >= 0"
        raise DataError(f"{rec.forces} line {r}: negative {'voltage' if volt else 'force'} (expected {want})")
    if volt:
        g = finfo["glove"]
        values = glove.notch(values, rate, float(g.get("mains_hz", 50.0)))
        try:
            values = glove.volts_to_newtons(np.clip(values, 0.0, None), g["v_in"], g["c1"], g["c2"])
        except ValueError as e:
            raise DataError(f"{rec.forces}: {e}") from None
    if times is not None:
        values = glove.resample_to_frames(times, values, rec.n_frames, rec.fps, rec.force_offset)
    return values


def read_boxes(rec: SequenceRecord) -> np.ndarray:
    """Hand boxes ``x0, y0, x1, y1`` in pixels, T × 4 with NaN rows for frames without a box
    (format and tolerance of missing rows: ``manipred.data.boxes``)."""
    return once("boxes", rec.boxes, rec.n_frames, lambda: read_boxes_file(rec.boxes, rec.n_frames))


def write_dataset(root: str | Path, info: dict, rows: list[dict]) -> None:
    """Write dataset.json and manifest.csv atomically (used by ``synth``, the importers and tests)."""
    root = Path(root)
    write_json(root / "dataset.json", {"schema": SCHEMA, **info})
    cols = [c for c in COLUMNS if any(c in r for r in rows)] or [*REQUIRED, "video"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    w.writerows({c: r.get(c, "") for c in cols} for r in rows)
    write_text(root / "manifest.csv", buf.getvalue())
