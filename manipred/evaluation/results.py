"""Write a run's results: predictions.npz, metrics.json, report.md and plots/ (all atomically)."""
from __future__ import annotations

from pathlib import Path

from manipred.core.contract import SequencePrediction, save_predictions
from manipred.core.errors import ManipredError
from manipred.core.io import write_json, write_text


def write_results(preds: list[SequencePrediction], run_dir: str | Path, eval_settings: dict | None = None,
                  title: str = "manipred run", config_text: str | None = None, decision: dict | None = None,
                  plots: bool = True, untrained: bool = False) -> dict:
    """``untrained``: the model trained zero steps on purpose (``fit --eval_untrained``): metrics.json says
    ``"untrained": true`` and the report's first line says so, so the figures are not read as a result.
    ``plots=False`` writes no figures (and removes any left in ``plots/`` by an earlier run). ``decision``: the run's decision record ``{"rule": {name, **params}, "tuning": {...} | None}`` (as stored
    in the checkpoint); the metrics' decision block uses that rule and ``metrics["tuning"]`` records how it
    was tuned. Without it the evaluator's default (the stable rule of ``eval_settings``) is used. ``ci95`` /
    ``ci95_method``: bootstrap intervals of the headline metrics (``manipred.evaluation.stats``)."""
    from manipred.evaluation.metrics import EvalConfig, evaluate
    from manipred.evaluation.plots import clear_figures, plot_all
    from manipred.evaluation.report import render_report
    from manipred.evaluation.stats import ci95_of_predictions

    if not preds:
        raise ManipredError("no test predictions to evaluate (empty test fold?)")
    run_dir = Path(run_dir)
    try:
        cfg = EvalConfig(**(eval_settings or {}))
    except TypeError as e:
        raise ManipredError(f"eval settings: {e}") from None
    rule = None
    if decision is not None:
        from manipred.decision import build

        rule = build(decision["rule"])
    metrics = evaluate(preds, cfg, rule)
    metrics.update(ci95_of_predictions(preds, cfg, rule))
    if decision is not None:
        metrics["tuning"] = decision.get("tuning")
    if untrained:  # first in metrics.json, where a reader (or a script) looks first
        metrics = {"untrained": True, **metrics}
    save_predictions(preds, run_dir / "predictions.npz")
    write_json(run_dir / "metrics.json", metrics)
    if plots:
        plot_all(preds, metrics, run_dir / "plots")
    else:
        clear_figures(run_dir / "plots")
    write_text(run_dir / "report.md", render_report(metrics, title, config_text, plots))
    return metrics
