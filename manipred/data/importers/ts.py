"""``manipred import ts TRAIN.ts TEST.ts --out ROOT``: a UCR/UEA classification pair (the ``.ts`` format of
sktime and aeon) as a features-only dataset with ``split: predefined``: one T × D sequence per case, its class
the action of one object (``--object``, default the ``@problemName``). The format has no subjects and no touching
point. Timestamps and missing values are refused with the line they are on.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manipred.core.errors import DataError
from manipred.data.importers.common import finish, parser, safe_name, staged
from manipred.core.io import save_npy
from manipred.data.reads import is_number, read_text


@dataclass
class TsFile:
    path: Path
    problem: str = ""
    labels: list[str] = field(default_factory=list)
    series: list[np.ndarray] = field(default_factory=list)  # T × D each
    targets: list[str] = field(default_factory=list)


def read_ts(path: str | Path) -> TsFile:
    """Parse one ``.ts`` file; every problem is a ``DataError`` naming the file and line."""
    path = Path(path)
    text = read_text(path, "does not exist", encoding="utf-8")
    ts = TsFile(path)
    tags: dict[str, str] = {}
    in_data, dims = False, None
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{path} line {no}"
        if not in_data:
            if not line.startswith("@"):
                raise DataError(f"{where}: expected a @tag header line or @data, got {line[:40]!r}")
            key, _, value = line[1:].partition(" ")
            key, value = key.lower(), value.strip()
            if key == "data":
                in_data = True
                _check_header(path, tags)
                continue
            if key == "classlabel":
                flag, *labels = value.split() or [""]
                if flag.lower() not in ("true", "false"):
                    raise DataError(f"{where}: @classLabel must be 'true LABEL ...' or 'false'")
                if flag.lower() == "true":
                    ts.labels = labels
                    if not ts.labels:
                        raise DataError(f"{where}: @classLabel true but no labels listed")
                    if len(set(ts.labels)) != len(ts.labels):
                        raise DataError(f"{where}: @classLabel lists a label twice")
            tags[key] = value
            continue
        values, target = _parse_case(line, where)
        dims = dims or len(values)
        if len(values) != dims:
            raise DataError(f"{where}: {len(values)} dimensions, earlier cases have {dims}")
        if target not in ts.labels:
            raise DataError(f"{where}: class {target!r} not declared in @classLabel ({' '.join(ts.labels)})")
        ts.series.append(np.stack(values, axis=1).astype(np.float32))
        ts.targets.append(target)
    if not in_data:
        raise DataError(f"{path}: no @data line (not a .ts file?)")
    if not ts.series:
        raise DataError(f"{path}: no cases after @data")
    ts.problem = tags.get("problemname", "")
    return ts


def _check_header(path: Path, tags: dict[str, str]) -> None:
    if tags.get("timestamps", "").lower() == "true":
        raise DataError(f"{path}: @timeStamps true is not supported (give values only, one per frame)")
    if tags.get("targetlabel", "").lower().split()[:1] == ["true"]:
        raise DataError(f"{path}: @targetLabel (regression) is not supported; needs @classLabel true LABEL ...")
    if tags.get("classlabel", "").lower().split()[:1] != ["true"]:
        raise DataError(f"{path}: needs '@classLabel true LABEL ...' before @data (unlabelled data cannot be "
                        f"trained on)")


def _parse_case(line: str, where: str) -> tuple[list[np.ndarray], str]:
    fields = line.split(":")
    if len(fields) < 2:
        raise DataError(f"{where}: expected 'v,v,...:CLASS' (dimensions separated by ':', the class last)")
    target = fields[-1].strip()
    values = []
    for d, f in enumerate(fields[:-1]):
        try:
            v = np.array([float(x) for x in f.split(",")], dtype=np.float64)
        except ValueError:
            bad = next(x for x in f.split(",") if not is_number(x)).strip()
            hint = " (missing values are not supported: fill them first)" if bad == "?" else ""
            raise DataError(f"{where}: dimension {d + 1}: {bad!r} is not a number{hint}") from None
        if not np.isfinite(v).all():
            raise DataError(f"{where}: dimension {d + 1}: NaN or inf value (missing values are not supported: "
                            f"fill them first)")
        values.append(v)
    lengths = {len(v) for v in values}
    if len(lengths) != 1:
        raise DataError(f"{where}: dimensions of one case differ in length ({sorted(lengths)})")
    return values, target


def import_ts(train: str | Path, test: str | Path, out: str | Path, object_name: str | None = None,
              subject: str = "unknown", fps: float = 30.0, force: bool = False) -> dict:
    """Write the pair as a dataset at ``out``; returns a summary (counts per split, classes, dimensions)."""
    a, b = read_ts(train), read_ts(test)
    if a.labels != b.labels:
        raise DataError(f"{test}: @classLabel {' '.join(b.labels)} differs from {train}'s {' '.join(a.labels)}")
    d_a, d_b = a.series[0].shape[1], b.series[0].shape[1]
    if d_a != d_b:
        raise DataError(f"{test}: {d_b} dimensions, {train} has {d_a}")
    obj = safe_name(object_name or a.problem or Path(train).stem)
    actions = [safe_name(x) for x in a.labels]
    if len(set(actions)) != len(actions):
        raise DataError(f"{train}: class labels {a.labels} are not distinct as names ({actions})")
    action_of = dict(zip(a.labels, actions))
    rows = []
    with staged(out, force) as tmp:
        for split, ts in (("train", a), ("test", b)):
            for i, (x, y) in enumerate(zip(ts.series, ts.targets)):
                sid = f"{split}_{i:05d}"
                save_npy(tmp / "features" / f"{sid}.npy", x)
                rows.append({"seq_id": sid, "subject": subject, "object": obj, "action": action_of[y],
                             "n_frames": x.shape[0], "touch_frame": "", "fps": fps,
                             "features": f"features/{sid}.npy", "split": split})
        finish(tmp, {"name": a.problem or obj, "source": {"format": "ts", "train": str(train), "test": str(test)},
                     "actions": {obj: actions}}, rows, out)
    lengths = [len(x) for x in a.series + b.series]
    return {"train": len(a.series), "test": len(b.series), "classes": len(actions), "dims": d_a,
            "object": obj, "lengths": (min(lengths), max(lengths))}


def main(argv: list[str]) -> int:
    p = parser("ts", "Import a UCR/UEA .ts train/test pair as a features-only dataset (split: predefined).")
    p.add_argument("train", help="the training .ts file")
    p.add_argument("test", help="the test .ts file")
    p.add_argument("--object", default=None, help="object name for the classes (default: @problemName)")
    p.add_argument("--subject", default="unknown", help="subject of every sequence (the format has none)")
    p.add_argument("--fps", type=float, default=30.0, help="sample rate, written as the manifest's fps")
    a = p.parse_args(argv)
    s = import_ts(a.train, a.test, a.out, a.object, a.subject, a.fps, a.force)
    print(f"wrote {a.out}: {s['train']} train + {s['test']} test sequences, {s['classes']} classes of object "
          f"{s['object']!r}, {s['dims']} dimensions, {s['lengths'][0]}-{s['lengths'][1]} frames; use "
          f"'split: predefined' (touch frames unknown)")
    return 0
