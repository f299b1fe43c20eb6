"""Reference early classifiers from aeon on the same train/test split as manipred (run in a separate venv).

    python -m venv /work/venvs/aeon && /work/venvs/aeon/bin/pip install aeon
    nice -n 10 /work/venvs/aeon/bin/python benchmarks/early_decisions_aeon.py DATA_DIR OUT.json [NAME ...] [--seed S]

DATA_DIR holds NAME/NAME_TRAIN.ts and NAME/NAME_TEST.ts (the UCR/UEA files bundled in the aeon wheel under
aeon/datasets/data/). For every NAME: aeon's ProbabilityThresholdEarlyClassifier and TEASER, both with a
TimeSeriesForestClassifier (100 trees) as the base classifier at aeon's default 20 classification points,
random_state 0 (``--seed S``: S, for the spread over seeds; give each seed its own OUT.json, whose entries
are keyed by NAME and classifier only); fitted on TRAIN, scored on TEST with aeon's own
``score`` (harmonic mean, accuracy, earliness) and timed (fit and predict wall seconds). Also 1-NN DTW
(``KNeighborsTimeSeriesClassifier(distance="dtw", n_neighbors=1)``, full-length accuracy, deterministic);
``--dtw-only`` runs that reference alone.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="early_decisions_aeon.py", description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path, help="folder with NAME/NAME_TRAIN.ts and NAME/NAME_TEST.ts")
    p.add_argument("out", type=Path, help="results JSON (extended in place, one per seed)")
    p.add_argument("names", nargs="*", help="data sets (default: the four development sets)")
    p.add_argument("--seed", type=int, default=0, help="random_state of both classifiers and their forests")
    p.add_argument("--dtw-only", action="store_true", help="only the 1-NN DTW reference")
    return p.parse_args(argv)


def main(argv: list[str]) -> int:
    from aeon.classification.early_classification import TEASER, ProbabilityThresholdEarlyClassifier
    from aeon.classification.distance_based import KNeighborsTimeSeriesClassifier
    from aeon.classification.interval_based import TimeSeriesForestClassifier
    from aeon.datasets import load_from_ts_file

    a = parse(argv)
    seed, data, out = a.seed, a.data, a.out
    names = a.names or ["ArrowHead", "ItalyPowerDemand", "OSULeaf", "ACSF1"]
    results = json.loads(out.read_text()) if out.is_file() else {}
    for name in names:
        Xtr, ytr = load_from_ts_file(str(data / name / f"{name}_TRAIN.ts"))
        Xte, yte = load_from_ts_file(str(data / name / f"{name}_TEST.ts"))
        t0 = time.perf_counter()
        knn = KNeighborsTimeSeriesClassifier(distance="dtw", n_neighbors=1).fit(Xtr, ytr)
        acc_dtw = float(np.mean(knn.predict(Xte) == yte))
        results.setdefault(name, {})["1NN-DTW"] = {"acc_full_length": acc_dtw,
                                                   "fit_predict_s": round(time.perf_counter() - t0, 1)}
        print(name, "1NN-DTW", results[name]["1NN-DTW"], flush=True)
        out.write_text(json.dumps(results, indent=1))
        for label, make in () if a.dtw_only else (
                ("ProbabilityThresholdEarlyClassifier",
                 lambda: ProbabilityThresholdEarlyClassifier(
                     estimator=TimeSeriesForestClassifier(n_estimators=100, random_state=seed), random_state=seed)),
                ("TEASER", lambda: TEASER(estimator=TimeSeriesForestClassifier(n_estimators=100, random_state=seed),
                                          random_state=seed))):
            clf = make()
            t0 = time.perf_counter()
            clf.fit(Xtr, ytr)
            t1 = time.perf_counter()
            hm, acc, earl = clf.score(Xte, yte)
            t2 = time.perf_counter()
            full = TimeSeriesForestClassifier(n_estimators=100, random_state=seed).fit(Xtr, ytr)
            acc_full = float(np.mean(full.predict(Xte) == yte))
            results.setdefault(name, {})[label] = {
                "hm": float(hm), "acc": float(acc), "earliness": float(earl), "acc_full_length": acc_full,
                "fit_s": round(t1 - t0, 1), "predict_s": round(t2 - t1, 1),
                "seed": seed, "n_train": int(len(ytr)), "n_test": int(len(yte)), "length": int(Xtr.shape[-1])}
            print(name, label, results[name][label], flush=True)
            out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
