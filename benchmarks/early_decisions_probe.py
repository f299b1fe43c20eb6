"""Diagnostics for benchmarks/early_decisions.md (not results of manipred's rules):

    python benchmarks/early_decisions_probe.py prefix RUN_DIR ...      # per-frame test accuracy at % observed
    python benchmarks/early_decisions_probe.py forest TS_DIR NAME      # how much class information prefixes hold
    python benchmarks/early_decisions_probe.py raw TS_DIR NAME         # linear vs forest on the first L values
    python benchmarks/early_decisions_probe.py curve RUN_DIR ...       # training per-frame accuracy over epochs

``prefix``: the final model's argmax accuracy on the test predictions (``RUN_DIR/predictions.npz``) at 5, 10, 15,
20, 25, 30, 50 and 100 % of each series observed — what any rule can build on (used to screen converter and
training settings with a cheap untuned ``fit``, ``--decision '{name: stable, k: 5, threshold: 0.5}'``).
``forest``: a random forest (300 trees, seed 0; scikit-learn) trained on summary statistics of the first
f % of each training series (mean, std, min, max, 10/25/50/75/90 % quantiles, mean and max |step change|) and
scored on the test series' first f %, for f = 10, 20, 30, 50, 100 %: an estimate of how separable the classes are
from prefixes alone, by a method that needs little data.
``raw``: a logistic regression (C 1) and a random forest (300 trees, seed 0) on the raw first L values of each
training series, scored on the test series' first L, for L = 1, 2, 3, 4, 6, 8, 12 and the full length: whether the
class information in short prefixes is linear in the values (a model that is still near-linear in its input,
as a net early in training is, gets only the logistic regression's share).
``curve``: the final model's training per-frame accuracy (``train/acc_frame`` of the run's CSV log, mean over an
epoch's logged steps, then over the n/16 epochs up to each point) at 1/8, 1/4, 1/2, 3/4 and all of its epochs, and
its rise over the last quarter: whether a run ended under-fitted. It is noisy on small sets (seeds of one setting
differ by ±0.01), so it supports an epoch count rather than setting one.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

FRACS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 1.0)


def prefix_acc(preds, fracs=FRACS) -> list[float]:
    out = []
    for f in fracs:
        ok = [p.probs[max(0, int(np.ceil(f * p.n_frames)) - 1)].argmax() == p.target for p in preds]
        out.append(float(np.mean(ok)))
    return out


def prefix_stats(x: np.ndarray, n: int) -> np.ndarray:
    s = x[:n, 0]
    d = np.abs(np.diff(s)) if n > 1 else np.zeros(1)
    return np.r_[s.mean(), s.std(), s.min(), s.max(), np.percentile(s, [10, 25, 50, 75, 90]), d.mean(), d.max()]


def read_split(ts_dir: Path, name: str) -> tuple[list, list, list, list]:
    """(train series, train labels, test series, test labels) of TS_DIR/NAME/NAME_{TRAIN,TEST}.ts."""
    sys.path.insert(0, str(Path(__file__).parent))
    from ts_to_manipred import read_ts

    _, xtr, ytr = read_ts(ts_dir / name / f"{name}_TRAIN.ts")
    _, xte, yte = read_ts(ts_dir / name / f"{name}_TEST.ts")
    return xtr, ytr, xte, yte


def forest(ts_dir: Path, name: str) -> None:
    from sklearn.ensemble import RandomForestClassifier

    xtr, ytr, xte, yte = read_split(ts_dir, name)
    cells = []
    for f in (0.1, 0.2, 0.3, 0.5, 1.0):
        a = np.array([prefix_stats(x, max(2, int(len(x) * f))) for x in xtr])
        b = np.array([prefix_stats(x, max(2, int(len(x) * f))) for x in xte])
        rf = RandomForestClassifier(300, random_state=0).fit(a, ytr)
        cells.append(f"{f:.0%}: {np.mean(rf.predict(b) == np.array(yte)):.2f}")
    print(name, "forest on prefix statistics, test accuracy", " ".join(cells))


def raw(ts_dir: Path, name: str) -> None:
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression

    xtr, ytr, xte, yte = read_split(ts_dir, name)
    n = min(len(x) for x in xtr + xte)
    print(f"{name}: test accuracy on the first L raw values, logistic regression / random forest")
    for L in sorted({min(L, n) for L in (1, 2, 3, 4, 6, 8, 12, n)}):
        a, b = np.array([x[:L, 0] for x in xtr]), np.array([x[:L, 0] for x in xte])
        lr = LogisticRegression(C=1.0, max_iter=2000).fit(a, ytr)
        rf = RandomForestClassifier(300, random_state=0).fit(a, ytr)
        print(f"L={L}: {np.mean(lr.predict(b) == np.array(yte)):.3f} / {np.mean(rf.predict(b) == np.array(yte)):.3f}")


def train_curve(run: Path) -> tuple[int, dict[int, float]]:
    """(epochs, {epoch: mean training per-frame accuracy}) from ``RUN/lightning_logs/version_*/metrics.csv``."""
    import csv

    logs = sorted(run.glob("lightning_logs/version_*/metrics.csv"))
    if not logs:
        sys.exit(f"{run}: no lightning_logs/version_*/metrics.csv (a manipred fit run with its CSV log expected)")
    acc: dict[int, list[float]] = {}
    with open(logs[-1]) as f:
        for row in csv.DictReader(f):
            if row.get("train/acc_frame"):
                acc.setdefault(int(row["epoch"]), []).append(float(row["train/acc_frame"]))
    if not acc:
        sys.exit(f"{logs[-1]}: no train/acc_frame rows")
    return max(acc) + 1, {e: float(np.mean(v)) for e, v in acc.items()}


def main(argv: list[str]) -> None:
    if argv[:1] == ["prefix"] and len(argv) > 1:
        from manipred.core.contract import load_predictions

        print("run | " + " | ".join(f"{f:.0%}" for f in FRACS))
        for run in argv[1:]:
            acc = prefix_acc(load_predictions(Path(run) / "predictions.npz"))
            print(f"{run} | " + " | ".join(f"{a:.2f}" for a in acc))
    elif argv[:1] == ["curve"] and len(argv) > 1:
        print("run | epochs | training acc_frame at 1/8 | 1/4 | 1/2 | 3/4 | end | rise over the last quarter")
        for run in argv[1:]:
            n, acc = train_curve(Path(run))
            at = [float(np.mean([a for e, a in acc.items() if n * f - max(1, n // 16) <= e < n * f]))
                  for f in (0.125, 0.25, 0.5, 0.75, 1.0)]
            print(f"{run} | {n} | " + " | ".join(f"{a:.3f}" for a in at) + f" | {at[-1] - at[-2]:+.3f}")
    elif argv[:1] == ["raw"] and len(argv) == 3:
        raw(Path(argv[1]), argv[2])
    elif argv[:1] == ["forest"] and len(argv) == 3:
        forest(Path(argv[1]), argv[2])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
