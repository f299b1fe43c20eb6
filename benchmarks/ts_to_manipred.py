"""Convert a UCR/UEA ``.ts`` train/test pair into a manipred features dataset (``split: predefined``).

    python benchmarks/ts_to_manipred.py NAME_TRAIN.ts NAME_TEST.ts OUT_ROOT [--pool N]

Each series becomes one sequence whose per-frame features are its channel values at that time step (T×D,
D = channels), standardised per channel with the mean/std of the *training* series (so no test statistic
leaks in). One object (the problem name, lower case) with the class labels as actions; ``subject`` is the
split name (train/test: nothing to group by), ``split`` train/test, ``touch_frame`` 0 (a time series has no
touching point; the touch-aligned metrics are then meaningless and the benchmark does not use them).
``--pool N`` (for long series): frame b summarises raw steps bN .. bN+N−1 (after standardisation) by their mean,
std, min and max (4·D features; a trailing partial block is kept), so a decision at frame b has seen exactly
the first (b+1)N steps and earliness (b+1)/(T/N) is the fraction of the raw series seen (up to the last block).
A small reader written for ``benchmarks/early_decisions.md``; equal- and unequal-length files, ``?`` = NaN is
refused (the manifest checks reject NaN features).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def read_ts(path: Path) -> tuple[str, list[np.ndarray], list[str]]:
    """(problem name, series as T×D arrays, class labels)."""
    name, series, labels, in_data = path.stem.rsplit("_", 1)[0], [], [], False
    for line in path.read_text().splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if not in_data:
            if s.lower().startswith("@problemname"):
                name = s.split(None, 1)[1]
            if s.lower() == "@data":
                in_data = True
            continue
        *dims, label = s.split(":")
        chans = [np.asarray([float(v) for v in d.split(",")], dtype=np.float64) for d in dims]
        x = np.stack(chans, 1)
        if np.isnan(x).any():
            raise ValueError(f"{path}: series {len(series) + 1} has missing values ('?'), not supported")
        series.append(x)
        labels.append(label.strip())
    if not series:
        raise ValueError(f"{path}: no @data rows")
    return name, series, labels


def pool(x: np.ndarray, n: int) -> np.ndarray:
    """T×D -> ceil(T/n)×4D: mean, std, min, max of each block of n steps (causal: block b ends at step bn+n−1)."""
    blocks = [x[i:i + n] for i in range(0, len(x), n)]
    return np.stack([np.concatenate([b.mean(0), b.std(0), b.min(0), b.max(0)]) for b in blocks])


def convert(train: Path, test: Path, out: Path, pool_n: int = 1) -> Path:
    from manipred.data.manifest import write_dataset

    name, xtr, ytr = read_ts(Path(train))
    _, xte, yte = read_ts(Path(test))
    allx = np.concatenate(xtr)
    mean, std = allx.mean(0), allx.std(0)
    std = np.where(std > 1e-12, std, 1.0)
    obj = name.lower()
    classes = sorted(set(ytr) | set(yte), key=lambda c: (len(c), c))
    (out / "features").mkdir(parents=True, exist_ok=True)
    rows = []
    for split, xs, ys in (("train", xtr, ytr), ("test", xte, yte)):
        for i, (x, y) in enumerate(zip(xs, ys)):
            sid = f"{split}{i:04d}"
            z = (x - mean) / std
            z = pool(z, pool_n) if pool_n > 1 else z
            np.save(out / "features" / f"{sid}.npy", z.astype(np.float32))
            rows.append({"seq_id": sid, "subject": split, "object": obj, "action": y, "n_frames": len(z),
                         "touch_frame": 0, "fps": 30, "features": f"features/{sid}.npy", "split": split})
    write_dataset(out, {"name": name, "actions": {obj: classes}}, rows)
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    n = 1
    if len(args) == 5 and args[3] == "--pool":
        n, args = int(args[4]), args[:3]
    if len(args) != 3 or n < 1:
        sys.exit("usage: ts_to_manipred.py NAME_TRAIN.ts NAME_TEST.ts OUT_ROOT [--pool N]")
    print(convert(Path(args[0]), Path(args[1]), Path(args[2]), n))
