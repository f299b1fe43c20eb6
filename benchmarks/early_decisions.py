"""Summarise benchmarks/early_decisions.sh: every decision rule on every run, as Markdown tables.

    python benchmarks/early_decisions.py OUT_DIR [--aeon OUT_DIR/aeon.json] > table.md

For each OUT_DIR/runs/NAME/MODEL (a ``manipred fit`` run): the rules are tuned on the run's
``tuning_predictions.npz`` (out-of-fold predictions of its 3 inner models on the *training* split; checked to hold
training sequences only) with objective ``hm``, then applied to its test ``predictions.npz`` with the one
evaluator (``manipred.evaluation.evaluate``). The inner models' predictions do not depend on the rule, so
re-tuning here gives what ``fit`` with the current code gives; for a run whose fit stored a rule tuned with the
current code (its stored rule has ``min_frames``; the .sh fits use the default tuning), the ``default`` row is checked to equal fit's
``metrics.json``. Full-length accuracy = argmax at the last frame; acc_video as metrics.json.
``--calibration`` also prints per-frame accuracy and mean top probability at 10 / 25 / 50 / 100 % observed,
out-of-fold (inner models) against test (final model).
"""
from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import numpy as np

from manipred.core.contract import load_predictions
from manipred.decision import build
from manipred.decision.tuning import TuningConfig, tune
from manipred.evaluation import evaluate

MODELS = ("lstm", "gru", "tcn", "minirocket")  # the encoders early_decisions.sh runs
DEFAULT = "**default**: threshold/top, gate, conservative"
RULES = [("stable (k=5, τ=0.5)", {"name": "stable"}, None),
         (DEFAULT, {"name": "threshold"}, TuningConfig()),
         ("threshold/top, no gate, best (the previous default)", {"name": "threshold", "min_frames": 0},
          TuningConfig(select="best")),
         ("threshold/margin", {"name": "threshold", "confidence": "margin"}, TuningConfig()),
         ("threshold/entropy", {"name": "threshold", "confidence": "entropy"}, TuningConfig()),
         ("threshold/top + temperature", {"name": "threshold"}, TuningConfig(calibration="temperature")),
         ("teaser", {"name": "teaser"}, TuningConfig())]


def _fmt(v) -> str:
    return "–" if v is None else f"{v:.3f}"


def last_frame_acc(preds) -> float:
    return float(np.mean([p.class_names[p.probs[p.mask][-1].argmax()] == p.class_names[p.target] for p in preds]))


def rows_for(run: Path) -> list[dict]:
    test, oof = load_predictions(run / "predictions.npz"), load_predictions(run / "tuning_predictions.npz")
    assert all(p.seq_id.startswith("train") for p in oof), f"{run}: tuning predictions hold non-training sequences"
    assert all(p.seq_id.startswith("test") for p in test), f"{run}: test predictions hold training sequences"
    m = json.loads((run / "metrics.json").read_text())
    base = {"full": last_frame_acc(test), "acc_video": m["acc_video"]}
    out = []
    for label, spec, cfg in RULES:
        t0 = time.perf_counter()
        rule = build(spec)
        info = None
        if cfg is not None:
            rule, info = tune(rule, oof, cfg)
        mm = evaluate(test, rule=rule)
        out.append({**base, "rule": label, "acc": mm["decision"]["acc"], "earliness": mm["earliness"],
                    "hm": mm["hm"], "auc": mm["decision_curve"]["auc"], "ece": mm["ece"],
                    "params": {k: v for k, v in rule.params().items()
                               if k in ("k", "threshold", "min_frames", "temperature")},
                    "train_hm": None if info is None else info["on_tuning_data"]["hm"],
                    "seconds": time.perf_counter() - t0, "acc_video_after": mm["acc_video"]})
        assert mm["acc_video"] == m["acc_video"], f"{run}: the rule changed acc_video"
        if label == DEFAULT and "min_frames" in m["decision"]["rule"]:
            assert abs(mm["hm"] - m["hm"]) < 1e-12, f"{run}: re-tuned default differs from fit's ({mm['hm']} vs {m['hm']})"
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--aeon", nargs="*", default=[])
    ap.add_argument("--calibration", action="store_true")
    a = ap.parse_args()
    out = Path(a.out)
    ref: dict = {}
    for f in a.aeon:
        for name, v in json.loads(Path(f).read_text()).items():
            ref.setdefault(name, {}).update(v)
    summary = {}
    for dset in sorted(p.name for p in (out / "runs").iterdir() if p.is_dir()):
        print(f"\n### {dset}\n")
        print("| model | rule | full-length acc. | acc_video | decision acc. | earliness | HM | curve AUC | tuned (k, threshold, min_frames, T) | HM on training OOF |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for model in MODELS:
            run = out / "runs" / dset / model
            if not (run / "tuning_predictions.npz").is_file():
                continue
            for r in rows_for(run):
                p = r["params"]
                print(f"| {model} | {r['rule']} | {r['full']:.3f} | {r['acc_video']:.3f} | {r['acc']:.3f} | "
                      f"{r['earliness']:.3f} | **{r['hm']:.3f}** | {r['auc']:.3f} | {p['k']}, {p['threshold']:.3g}, "
                      f"{p['min_frames']}, {p['temperature']:.3g} | {_fmt(r['train_hm'])} |")
                summary.setdefault(dset, []).append({"model": model, **r})
        for label, v in (ref.get(dset) or ref.get(re.sub(r"p\d+$", "", dset)) or {}).items():  # NAMEpN: NAME's
            if "hm" not in v:  # 1-NN DTW: a full-length reference only
                print(f"| aeon {label} | – | {v['acc_full_length']:.3f} | – | – | – | – | – | – | – |")
                continue
            print(f"| aeon {label} (TSF 100 trees) | own | {v['acc_full_length']:.3f} | – | {v['acc']:.3f} | "
                  f"{v['earliness']:.3f} | **{v['hm']:.3f}** | – | fit {v['fit_s']} s, predict {v['predict_s']} s | – |")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    if a.calibration:
        calibration_table(out)


def at_fraction(preds, frac: float) -> tuple[float, float]:
    rows = [p.probs[max(0, int(np.ceil(frac * p.n_frames)) - 1)] for p in preds]
    return (float(np.mean([r.argmax() == p.target for r, p in zip(rows, preds)])),
            float(np.mean([r.max() for r in rows])))


def oracle_hm(preds) -> float:
    """The best HM of threshold/top over its whole (k, threshold, min_frames) grid chosen *on these
    predictions* (an upper bound for the rule family with this model; not a result)."""
    from manipred.decision.outcomes import Precomputed

    rule = build({"name": "threshold"})
    pre = Precomputed(rule, preds)
    best = 0.0
    for c in rule.candidates(preds):
        ok, e, _ = pre.arrays(rule.with_params(**c))
        a, b = ok.mean(), 1 - e.mean()
        best = max(best, 0.0 if a + b == 0 else 2 * a * b / (a + b))
    return float(best)


def calibration_table(out: Path) -> None:
    """Do the inner models' out-of-fold predictions look like the final model's test predictions? And the
    best HM the threshold family could reach on each (its grid chosen on those very predictions)."""
    fracs = (0.1, 0.25, 0.5, 1.0)
    print("\n| set | model | predictions | " + " | ".join(f"acc / mean top p at {f:.0%}" for f in fracs)
          + " | threshold-family HM, grid chosen on these predictions (bound) |")
    print("|---|---|---|" + "---|" * (len(fracs) + 1))
    for run in sorted(p for p in (out / "runs").glob("*/*") if (p / "predictions.npz").is_file()):
        for name, file in (("inner, out-of-fold", "tuning_predictions.npz"), ("final, test", "predictions.npz")):
            preds = load_predictions(run / file)
            cells = [f"{a:.2f} / {c:.2f}" for a, c in (at_fraction(preds, f) for f in fracs)] + [f"{oracle_hm(preds):.3f}"]
            print(f"| {run.parent.name} | {run.name} | {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
