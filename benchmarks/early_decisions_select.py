"""How the default decision tuning was chosen: every variant re-tuned on saved training-fold predictions.

    python benchmarks/early_decisions_select.py RUN_DIR [RUN_DIR ...] [--json OUT.json]

For each RUN_DIR (a ``manipred fit`` run with ``tuning_predictions.npz``, the out-of-fold predictions of its
inner models on the training fold, and ``predictions.npz`` on the test fold; a crossval run: every fold under
RUN_DIR/folds/, pooled) and each variant (rule × time gate on/off × selection): tune on the training
predictions only, then decide the test predictions with the one evaluator's code path. Prints test HM,
accuracy and earliness per variant and run, and the mean test HM over the runs given.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from manipred.core.contract import load_predictions
from manipred.decision import build
from manipred.decision.outcomes import Precomputed
from manipred.decision.tuning import TuningConfig, tune

VARIANTS = {
    "threshold, no gate, best": ({"name": "threshold", "min_frames": 0}, TuningConfig(select="best")),
    "threshold, gate, best": ({"name": "threshold"}, TuningConfig(select="best")),
    "threshold, no gate, conservative 0.5": ({"name": "threshold", "min_frames": 0},
                                             TuningConfig(select="conservative", tolerance=0.5)),
    "threshold, no gate, conservative 1": ({"name": "threshold", "min_frames": 0},
                                           TuningConfig(select="conservative", tolerance=1.0)),
    "threshold, gate, conservative 0.5": ({"name": "threshold"}, TuningConfig(select="conservative", tolerance=0.5)),
    "threshold, gate, conservative 1": ({"name": "threshold"}, TuningConfig(select="conservative", tolerance=1.0)),
    "threshold/margin, gate, conservative 1": ({"name": "threshold", "confidence": "margin"}, TuningConfig()),
    "threshold, gate, conservative 2": ({"name": "threshold"}, TuningConfig(select="conservative", tolerance=2.0)),
    "teaser, no gate, best": ({"name": "teaser", "min_frames": 0}, TuningConfig(select="best")),
    "teaser, gate, best": ({"name": "teaser"}, TuningConfig(select="best")),
    "teaser, no gate, conservative 1": ({"name": "teaser", "min_frames": 0}, TuningConfig()),
    "teaser, gate, conservative 0.5": ({"name": "teaser"}, TuningConfig(select="conservative", tolerance=0.5)),
    "teaser, gate, conservative 1": ({"name": "teaser"}, TuningConfig()),
    "teaser, gate, conservative 2": ({"name": "teaser"}, TuningConfig(select="conservative", tolerance=2.0)),
}


def fold_dirs(run: Path) -> list[Path]:
    folds = sorted(p for p in (run / "folds").glob("*") if (p / "tuning_predictions.npz").is_file())
    return folds or [run]


def score(run: Path, spec: dict, cfg: TuningConfig) -> dict:
    """Tuned per fold on that fold's training predictions, decided on its test predictions, pooled."""
    correct, ear, params = [], [], []
    for fold in fold_dirs(run):
        oof, test = load_predictions(fold / "tuning_predictions.npz"), load_predictions(fold / "predictions.npz")
        assert not {p.seq_id for p in oof} & {p.seq_id for p in test}, f"{fold}: tuning and test overlap"
        rule, _ = tune(build(spec), oof, cfg)
        c, e, _ = Precomputed(rule, test).arrays(rule)
        correct.append(c), ear.append(e), params.append((rule.k, round(rule.threshold, 3), rule.min_frames))
    acc, e = float(np.concatenate(correct).mean()), float(np.concatenate(ear).mean())
    return {"acc": acc, "earliness": e, "hm": 2 * acc * (1 - e) / (acc + 1 - e) if acc + 1 - e > 0 else 0.0,
            "params": params}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    runs = [Path(r) for r in a.runs if any((f / "predictions.npz").is_file() for f in fold_dirs(Path(r)))]
    names = ["/".join(r.parts[-2:]) for r in runs]
    names = [n if names.count(n) == 1 else f"{r.parts[-4]}:{n}" for n, r in zip(names, runs)]  # same set/model twice
    res = {v: {n: score(r, *VARIANTS[v]) for n, r in zip(names, runs)} for v in VARIANTS}
    print("| variant | " + " | ".join(names) + " | mean |")
    print("|---|" + "---|" * (len(names) + 1))
    for v, row in res.items():
        cells = [f"{row[n]['hm']:.3f} ({row[n]['acc']:.2f}, {row[n]['earliness']:.2f})" for n in names]
        print(f"| {v} | " + " | ".join(cells) + f" | **{np.mean([row[n]['hm'] for n in names]):.3f}** |")
    sets = sorted({n.split(":")[-1].split("/")[0] for n in names})
    print("\nBest model per set (the goal's \"manipred's best model\"), per variant:\n")
    print("| variant | " + " | ".join(sets) + " |")
    print("|---|" + "---|" * len(sets))
    for v, row in res.items():
        best = {s: max(row[n]["hm"] for n in names if n.split(":")[-1].split("/")[0] == s) for s in sets}
        print(f"| {v} | " + " | ".join(f"{best[s]:.3f}" for s in sets) + " |")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
