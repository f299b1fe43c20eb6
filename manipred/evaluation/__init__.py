"""The one evaluator: metrics, plots and report tables from ``SequencePrediction`` lists."""
from __future__ import annotations

from manipred.evaluation.folds import aggregate
from manipred.evaluation.metrics import EvalConfig, evaluate
from manipred.evaluation.scores import decision_frame, entropy, video_scores
from manipred.evaluation.report import compare_runs, render_report

__all__ = ["EvalConfig", "evaluate", "decision_frame", "video_scores", "entropy", "aggregate",
           "render_report", "compare_runs", "plot_all"]


def __getattr__(name: str):
    # matplotlib is imported only when a plot is asked for
    if name == "plot_all":
        from manipred.evaluation.plots import plot_all

        return plot_all
    raise AttributeError(f"module 'manipred.evaluation' has no attribute {name!r}")
