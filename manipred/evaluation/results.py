"""Write a run's results: predictions.npz, metrics.json, report.md and plots/ (all atomically)."""
from __future__ import annotations

from pathlib import Path

from manipred.core.contract import SequencePrediction, save_predictions
from manipred.core.errors import ManipredError
from manipred.core.io import write_json, write_text
from manipred.decision import build
from manipred.evaluation.metrics import EvalConfig, evaluate
from manipred.evaluation.report import render_report
from manipred.evaluation.stats import ci95_of_predictions


def write_results(preds: list[SequencePrediction], run_dir: str | Path, eval_settings: dict | None = None,
                  title: str = "manipred run", config_text: str | None = None, decision: dict | None = None,
                  plots: bool = True, untrained: bool = False) -> dict:
    """Evaluate ``preds`` and write the run's results. ``decision``: the run's decision record (``{"rule": spec,
    "tuning": ...}``, as stored in the checkpoint), else the stable rule of ``eval_settings``. ``untrained``:
    the model trained zero steps on purpose (``fit --eval_untrained``); metrics.json and the report say so
    first, so the figures are not read as a result."""
    if not preds:
        raise ManipredError("no test predictions to evaluate (empty test fold?)")
    try:
        cfg = EvalConfig(**(eval_settings or {}))
    except TypeError as e:
        raise ManipredError(f"eval settings: {e}") from None
    rule = None if decision is None else build(decision["rule"])
    metrics = evaluate(preds, cfg, rule)
    metrics.update(ci95_of_predictions(preds, cfg, rule))
    if decision is not None:
        metrics["tuning"] = decision.get("tuning")
    if untrained:
        metrics = {"untrained": True, **metrics}
    write_outputs(preds, metrics, run_dir, title, config_text, plots)
    return metrics


def write_outputs(preds: list[SequencePrediction], metrics: dict, run_dir: str | Path, title: str,
                  config_text: str | None = None, plots: bool = True) -> None:
    """``plots=False`` writes no figures and removes any left in ``plots/`` by an earlier run."""
    from manipred.evaluation.plots import clear_figures, plot_all  # matplotlib, only when writing

    run_dir = Path(run_dir)
    save_predictions(preds, run_dir / "predictions.npz")
    write_json(run_dir / "metrics.json", metrics)
    if plots:
        plot_all(preds, metrics, run_dir / "plots")
    else:
        clear_figures(run_dir / "plots")
    write_text(run_dir / "report.md", render_report(metrics, title, config_text, plots))
