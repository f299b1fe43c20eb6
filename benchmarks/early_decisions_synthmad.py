"""SynthMAD before/after for benchmarks/early_decisions.md: the same test predictions of a leave-one-subject-out
``manipred crossval`` (or of one ``fit``), decided by the old fixed rule (stable, k=5, τ=0.5: "before"), by the
default rule tuned on each fold's training predictions ("after"), and by the previous default (threshold,
no time gate, best objective).

    python benchmarks/early_decisions_synthmad.py RUN_DIR [--variants]

RUN_DIR: a crossval directory (every RUN_DIR/folds/*/ with ``predictions.npz`` and ``tuning_predictions.npz``)
or one fit run. "after" is re-tuned here on each fold's ``tuning_predictions.npz`` (out-of-fold predictions of
its inner models on that fold's *training* subjects) with the current defaults: that is what ``fit`` does,
and the inner models' predictions do not depend on the rule, so no retraining is needed. Predictions do not
depend on the rule either, so acc_video is the same before and after (printed to show it). Per object, pooled
over the folds: decision accuracy, earliness, HM, the median decision frame relative to the touching point,
and the fraction of clips decided. ``--variants`` adds other rules and tuning settings.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from manipred.core.contract import load_predictions
from manipred.decision import UNTUNED_FALLBACK, build
from manipred.decision.outcomes import hm, outcomes
from manipred.decision.tuning import TuningConfig, tune
from manipred.evaluation import evaluate

RULES = {"before (stable k=5, τ=0.5)": (UNTUNED_FALLBACK, None),
         "after (default: threshold, gate, conservative)": ({"name": "threshold"}, TuningConfig()),
         "conservative, tolerance 0.5": ({"name": "threshold"}, TuningConfig(tolerance=0.5)),
         "threshold, no gate, best": ({"name": "threshold", "min_frames": 0},
                                                  TuningConfig(select="best"))}
VARIANTS = {"teaser (default tuning)": ({"name": "teaser"}, TuningConfig()),
            "threshold/margin (default tuning)": ({"name": "threshold", "confidence": "margin"}, TuningConfig()),
            "threshold + temperature": ({"name": "threshold"}, TuningConfig(calibration="temperature")),
            "threshold, cost α=0.8": ({"name": "threshold"}, TuningConfig(objective="cost", alpha=0.8)),
            "threshold, gate, best": ({"name": "threshold"}, TuningConfig(select="best"))}


def folds(run: Path) -> list[Path]:
    return sorted(p for p in (run / "folds").glob("*") if (p / "predictions.npz").is_file()) or [run]


def rows(run: Path, rules: dict) -> dict:
    """rule label -> list of (object, correct, earliness, decision frame − touch or None, decided)."""
    out: dict = {label: [] for label in rules}
    acc_video = {label: [] for label in rules}
    params = {label: [] for label in rules}
    for fold in folds(run):
        test = load_predictions(fold / "predictions.npz")
        oof = load_predictions(fold / "tuning_predictions.npz")
        assert not {p.meta.get("subject") for p in oof} & {p.meta.get("subject") for p in test}, fold
        for label, (spec, cfg) in rules.items():
            rule = build(spec) if cfg is None else tune(build(spec), oof, cfg)[0]
            params[label].append((rule.k, round(rule.threshold, 3), rule.min_frames))
            acc_video[label].append(evaluate(test, rule=rule)["acc_video"])
            for p, o in zip(test, outcomes(rule, test)):
                dt = None if o.frame is None or p.touch_frame < 0 else o.frame - p.touch_frame
                out[label].append((p.meta.get("object"), o.correct, o.earliness, dt, o.frame is not None))
    return {"rows": out, "acc_video": acc_video, "params": params}


def table(res: dict) -> None:
    objects = sorted({r[0] for rs in res["rows"].values() for r in rs}) + ["all"]
    print("| object | rule | decision acc. | earliness | HM | median decision frame − touch | decided |")
    print("|---|---|---|---|---|---|---|")
    for o in objects:
        for label, rs in res["rows"].items():
            sel = [r for r in rs if o == "all" or r[0] == o]
            acc, e = float(np.mean([r[1] for r in sel])), float(np.mean([r[2] for r in sel]))
            dts = [r[3] for r in sel if r[3] is not None]
            med = f"{np.median(dts):+.0f}" if dts else "–"
            print(f"| {o} | {label} | {acc:.3f} | {e:.3f} | {hm(acc, e):.3f} | {med} | "
                  f"{np.mean([r[4] for r in sel]):.2f} |")
    for label in res["rows"]:
        print(f"\n{label}: acc_video per fold {[round(a, 3) for a in res['acc_video'][label]]}; "
              f"tuned (k, threshold, min_frames) per fold {res['params'][label]}")


def main(argv: list[str]) -> None:
    run = Path(argv[0])
    table(rows(run, RULES))
    if "--variants" in argv[1:]:
        print()
        table(rows(run, VARIANTS))


if __name__ == "__main__":
    main(sys.argv[1:])
