"""The paper's claims, tested on the paper study's runs: for each, the paired difference between the two runs
with `manipred report`'s statistics (paired bootstrap 95 % CI over the (fold, seed) units and sequences both runs
have, two-sided paired permutation p) and whether the claim holds at this size.

    python benchmarks/paper_findings.py runs/loso > benchmarks/paper_study_findings.md

RUNS is the study's output folder (`bash benchmarks/paper_study_loso.sh RUNS`). A claim whose runs are not
finished is a "not measured" row, named on stderr, and the exit status is 1.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from manipred.evaluation.paired import ALPHA, compare, significant
from manipred.evaluation.units import load_run_units

# (the paper's claim, run A, run B, metric, +1 when the claim is "B is better than A")
CLAIMS = [
    ("LSTM > SVM", "svm_hog", "lstm_hog", "acc_video", +1),
    ("LSTM > HMM", "hmm_hog", "lstm_hog", "acc_video", +1),
    ("HMM > SVM", "svm_hog", "hmm_hog", "acc_video", +1),
    ("CNN > HOG (LSTM on EfficientNet-Lite0 vs on HOG)", "lstm_hog", "lstm_effnet", "acc_video", +1),
    ("V+F > vision only", "lstm_hog", "vf_hog", "acc_video", +1),
    ("joint action + force model forces at least as well as the separate force LSTM", "force_lstm", "joint_vf",
     "force_mae", -1),
]
_PCT = {"acc_video", "acc_frame", "hm", "auc_observed"}


def _fmt(metric: str, v: float, signed: bool = False) -> str:
    if metric in _PCT:
        return f"{100 * v:+.1f} pts" if signed else f"{100 * v:.1f} %"
    return f"{v:+.3f}" if signed else f"{v:.3f}"


def finding(row: dict, better: int) -> str:
    """The claim in words: holds / the opposite / not detectable (``manipred report``'s rule: p < ``ALPHA`` and
    a CI without 0)."""
    if not significant(row):
        return "no difference detectable at this size"
    return "holds" if row["delta"] * better > 0 else "does not hold (the opposite is significant)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path)
    a = ap.parse_args()
    cache, rows, sizes, missing = {}, [], {}, []
    for claim, run_a, run_b, metric, better in CLAIMS:
        for name in (run_a, run_b):
            if name not in cache:
                cache[name] = load_run_units(a.runs / name) if (a.runs / name).is_dir() else None
        gone = [str(a.runs / n) for n in (run_a, run_b) if cache[n] is None]
        res = None if gone else compare(cache[run_a], cache[run_b]).get(metric)
        if res is None:
            why = f"{' and '.join(gone)}: no finished run" if gone else f"no shared (fold, seed) unit with {metric}"
            missing.append(why)
            rows.append(f"| {claim} | {metric} | {run_a} | {run_b} | – | – | – | not measured ({why}) |")
            continue
        lo, hi = res["ci95"] or (float("nan"),) * 2
        sizes.setdefault(metric, set()).add((res["n_units"], res["n_sequences"]))
        rows.append(f"| {claim} | {metric} | {run_a}: {_fmt(metric, res['a'])} | {run_b}: {_fmt(metric, res['b'])} | "
                    f"{_fmt(metric, res['delta'], True)} | [{_fmt(metric, lo, True)}, {_fmt(metric, hi, True)}] | "
                    f"{res['p']:.3g} | {finding(res, better)} |")
    units = "; ".join(f"{metric}: " + ", ".join(f"{u} (fold, seed) units and {n} sequences" for u, n in sorted(v))
                      for metric, v in sizes.items())
    print("| the paper's claim | metric | A | B | Δ = B − A | 95 % CI of Δ | p | on SynthMAD/SynthHAF |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\nPaired over {units}. 95 % CI: paired bootstrap over those units and sequences; p: two-sided paired "
          f"permutation test; a claim holds when Δ goes its way with p < {ALPHA} and a CI without 0 (`manipred report`'s "
          f"rule). Lower force MAE is better.")
    for why in missing:
        print(f"paper_findings: {why}", file=sys.stderr)
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
