"""Convert a UCR/UEA ``.ts`` train/test pair into a manipred features dataset (``split: predefined``).

    python benchmarks/ts_to_manipred.py NAME_TRAIN.ts NAME_TEST.ts OUT_ROOT [--pool N] [--stats S,S,...]

Each series becomes one sequence whose per-frame features are its channel values at that time step (T×D,
D = channels), standardised per channel with the mean/std of the *training* series (so no test statistic
leaks in). One object (the problem name, lower case) with the class labels as actions; ``subject`` is the
split name (train/test: nothing to group by), ``split`` train/test, ``touch_frame`` 0 (a time series has no
touching point; the touch-aligned metrics are then meaningless and the benchmark does not use them).
``--pool N`` (for long series): frame b summarises raw steps bN .. bN+N−1 (after standardisation) by the
statistics of ``--stats`` (default all of ``STATS``: mean, std, min, max, first, last, slope = least-squares
slope per step, absdiff = mean absolute step-to-step change; S·D features, statistic-major; a trailing partial
block is kept), so a decision at frame b has seen exactly the first (b+1)N steps and earliness (b+1)/(T/N) is the
fraction of the raw series seen (up to the last block). ``--stats mean,std,min,max`` gives the earlier
4-statistic converter. Each statistic of a block uses that block's steps only: nothing is normalised by later data.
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


STATS = ("mean", "std", "min", "max", "first", "last", "slope", "absdiff")


def block_stats(b: np.ndarray, stats=STATS) -> np.ndarray:
    """n×D block -> S·D: the statistics ``stats`` (names from ``STATS``) of each channel, statistic-major."""
    t = np.arange(len(b)) - (len(b) - 1) / 2
    fns = {"mean": lambda: b.mean(0), "std": lambda: b.std(0), "min": lambda: b.min(0), "max": lambda: b.max(0),
           "first": lambda: b[0], "last": lambda: b[-1],
           "slope": lambda: (t[:, None] * (b - b.mean(0))).sum(0) / max(float((t ** 2).sum()), 1e-12),
           "absdiff": lambda: np.abs(np.diff(b, axis=0)).mean(0) if len(b) > 1 else np.zeros(b.shape[1])}
    return np.concatenate([fns[s]() for s in stats])


def pool(x: np.ndarray, n: int, stats=STATS) -> np.ndarray:
    """T×D -> ceil(T/n)×(S·D): ``block_stats`` of each block of n steps (causal: block b ends at step bn+n−1)."""
    return np.stack([block_stats(x[i:i + n], stats) for i in range(0, len(x), n)])


def parse_stats(text: str) -> tuple[str, ...]:
    stats = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in stats if s not in STATS]
    if not stats or bad or len(set(stats)) != len(stats):
        raise ValueError(f"--stats {text!r}: expected distinct names from {','.join(STATS)}")
    return stats


def convert(train: Path, test: Path, out: Path, pool_n: int = 1, stats=STATS) -> Path:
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
            z = pool(z, pool_n, stats) if pool_n > 1 else z
            np.save(out / "features" / f"{sid}.npy", z.astype(np.float32))
            rows.append({"seq_id": sid, "subject": split, "object": obj, "action": y, "n_frames": len(z),
                         "touch_frame": 0, "fps": 30, "features": f"features/{sid}.npy", "split": split})
    write_dataset(out, {"name": name, "actions": {obj: classes}}, rows)
    return out


def main(argv: list[str]) -> Path:
    import argparse

    p = argparse.ArgumentParser(prog="ts_to_manipred.py", description=__doc__.split("\n\n")[0])
    p.add_argument("train", type=Path)
    p.add_argument("test", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--pool", type=int, default=1, help="steps per frame (long series); 1: every step a frame")
    p.add_argument("--stats", default=",".join(STATS), help=f"per-block statistics with --pool (from {','.join(STATS)})")
    a = p.parse_args(argv)
    if a.pool < 1:
        p.error(f"--pool must be >= 1, got {a.pool}")
    try:
        stats = parse_stats(a.stats)
    except ValueError as e:
        p.error(str(e))
    return convert(a.train, a.test, a.out, a.pool, stats)


if __name__ == "__main__":
    print(main(sys.argv[1:]))
