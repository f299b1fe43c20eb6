"""SynthMAD before/after for benchmarks/early_decisions.md: the same test predictions of one fit, decided by
today's fixed rule (stable, k=5, τ=0.5: "before") and by the rule fit tuned on the training fold ("after").

    python benchmarks/early_decisions_synthmad.py RUN_DIR [--variants]

Predictions do not depend on the rule, so "before" needs no second training run (acc_video is the same by
construction, and printed to show it). Per object: decision accuracy, earliness, HM, and the median decision
frame relative to the touching point (frames; time_to_reliable). ``--variants`` also re-tunes other rules and
objectives on the run's ``tuning_predictions.npz`` (training fold only) and applies them to the same test
predictions.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from manipred.contract import load_predictions
from manipred.decision import UNTUNED_FALLBACK, build
from manipred.evaluation import evaluate


def main(run: Path) -> None:
    preds = load_predictions(run / "predictions.npz")
    after_rule = build(json.loads((run / "metrics.json").read_text())["decision"]["rule"])
    res = {name: evaluate(preds, rule=r) for name, r in (("before", build(UNTUNED_FALLBACK)), ("after", after_rule))}
    print(f"after = {after_rule!r}; acc_video before {res['before']['acc_video']:.3f}, after {res['after']['acc_video']:.3f}\n")
    print("| object | rule | decision acc. | earliness | HM | median decision frame − touch | decided |")
    print("|---|---|---|---|---|---|---|")
    objects = list(res["after"]["decision"]["per_object"]) + ["all"]
    for o in objects:
        for name in ("before", "after"):
            m = res[name]
            d = m["decision"] if o == "all" else m["decision"]["per_object"][o]
            t = m["time_to_reliable"] if o == "all" else m["time_to_reliable"]["per_object"][o]
            med = "–" if t.get("median") is None else f"{t['median']:+.0f}"
            print(f"| {o} | {name} | {d['acc']:.3f} | {d['earliness']:.3f} | {d['hm']:.3f} | {med} | "
                  f"{d['fraction_decided']:.2f} |")


def variants(run: Path) -> None:
    from manipred.decision.tuning import TuningConfig, tune

    test, oof = load_predictions(run / "predictions.npz"), load_predictions(run / "tuning_predictions.npz")
    print("\n| rule | tuning | tuned k, threshold | decision acc. | earliness | HM | per object (acc, earliness) |")
    print("|---|---|---|---|---|---|---|")
    for spec in ({"name": "threshold"}, {"name": "threshold", "confidence": "margin"}, {"name": "teaser"}):
        for cfg in (TuningConfig(), TuningConfig(calibration="temperature"), TuningConfig(objective="cost", alpha=0.8)):
            r, _ = tune(build(spec), oof, cfg)
            m = evaluate(test, rule=r)
            po = ", ".join(f"{o} {v['acc']:.2f} / {v['earliness']:.2f}" for o, v in m["decision"]["per_object"].items())
            how = cfg.objective + (f" α={cfg.alpha}" if cfg.objective == "cost" else "") + \
                (" + temperature" if cfg.calibration == "temperature" else "")
            print(f"| {spec['name']}{'/' + spec['confidence'] if 'confidence' in spec else ''} | {how} | {r.k}, "
                  f"{r.threshold:.3g} | {m['decision']['acc']:.3f} | {m['earliness']:.3f} | {m['hm']:.3f} | {po} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
    if "--variants" in sys.argv[2:]:
        variants(Path(sys.argv[1]))
