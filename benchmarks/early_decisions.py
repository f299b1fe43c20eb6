"""Summarise benchmarks/early_decisions.sh: every decision rule on every run, as Markdown tables.

    python benchmarks/early_decisions.py OUT_DIR [--aeon OUT_DIR/aeon.json] > table.md

For each OUT_DIR/runs/NAME/MODEL (a ``manipred fit`` run): the rules are tuned on the run's
``tuning_predictions.npz`` (out-of-fold predictions of its 3 inner models on the *training* split; checked to hold
training sequences only) with objective ``hm``, then applied to its test ``predictions.npz`` with the one
evaluator (``manipred.evaluation.evaluate``). ``default`` is the rule fit itself tuned and stored (it must equal
``threshold/top``: checked). Full-length accuracy = argmax at the last frame; acc_video as metrics.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from manipred.contract import load_predictions
from manipred.decision import build
from manipred.decision.tuning import TuningConfig, tune
from manipred.evaluation import evaluate

RULES = [("stable (k=5, τ=0.5)", {"name": "stable"}, "none"),
         ("threshold/top", {"name": "threshold", "confidence": "top"}, "none"),
         ("threshold/margin", {"name": "threshold", "confidence": "margin"}, "none"),
         ("threshold/entropy", {"name": "threshold", "confidence": "entropy"}, "none"),
         ("threshold/top + temperature", {"name": "threshold", "confidence": "top"}, "temperature"),
         ("teaser", {"name": "teaser"}, "none")]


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
    for label, spec, cal in RULES:
        t0 = time.perf_counter()
        rule = build(spec)
        info = None
        if rule.needs_tuning or cal != "none":
            rule, info = tune(rule, oof, TuningConfig(calibration=cal))
        mm = evaluate(test, rule=rule)
        out.append({**base, "rule": label, "acc": mm["decision"]["acc"], "earliness": mm["earliness"],
                    "hm": mm["hm"], "auc": mm["decision_curve"]["auc"], "ece": mm["ece"],
                    "params": {k: v for k, v in rule.params().items() if k in ("k", "threshold", "temperature")},
                    "train_hm": None if info is None else info["on_tuning_data"]["hm"],
                    "seconds": time.perf_counter() - t0, "acc_video_after": mm["acc_video"]})
        if label == "threshold/top":
            assert abs(mm["hm"] - m["hm"]) < 1e-12, f"{run}: re-tuned default differs from fit's ({mm['hm']} vs {m['hm']})"
            assert mm["acc_video"] == m["acc_video"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--aeon", default=None)
    a = ap.parse_args()
    out = Path(a.out)
    ref = json.loads(Path(a.aeon).read_text()) if a.aeon else {}
    summary = {}
    for dset in sorted(p.name for p in (out / "runs").iterdir() if p.is_dir()):
        print(f"\n### {dset}\n")
        print("| model | rule | full-length acc. | acc_video | decision acc. | earliness | HM | curve AUC | tuned (k, threshold, T) | HM on training OOF |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for model in ("lstm", "gru", "tcn"):
            run = out / "runs" / dset / model
            if not (run / "tuning_predictions.npz").is_file():
                continue
            for r in rows_for(run):
                p = r["params"]
                print(f"| {model} | {r['rule']} | {r['full']:.3f} | {r['acc_video']:.3f} | {r['acc']:.3f} | "
                      f"{r['earliness']:.3f} | **{r['hm']:.3f}** | {r['auc']:.3f} | {p['k']}, {p['threshold']:.3g}, "
                      f"{p['temperature']:.3g} | {_fmt(r['train_hm'])} |")
                summary.setdefault(dset, []).append({"model": model, **r})
        for label, v in (ref.get(dset) or {}).items():
            print(f"| aeon {label} (TSF 100 trees) | own | {v['acc_full_length']:.3f} | – | {v['acc']:.3f} | "
                  f"{v['earliness']:.3f} | **{v['hm']:.3f}** | – | fit {v['fit_s']} s, predict {v['predict_s']} s | – |")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))


if __name__ == "__main__":
    main()
