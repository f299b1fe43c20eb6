"""Report tables and plots from ``evaluate`` dicts."""
from __future__ import annotations

import numpy as np
import pytest

from manipred.core.contract import SequencePrediction
from manipred.evaluation import EvalConfig, aggregate, compare_runs, evaluate, render_report

OBJECTS = {"cup": ["drink", "pound", "shake", "move", "pour"], "sponge": ["squeeze", "flip", "wash", "wipe", "scratch"]}
CLASSES = [f"{o}/{a}" for o, acts in OBJECTS.items() for a in acts]


def make_preds(seed: int = 0, forces: bool = True) -> list[SequencePrediction]:
    rng = np.random.default_rng(seed)
    preds = []
    for i in range(20):
        c = i % len(CLASSES)
        T = int(rng.integers(30, 50))
        touch = int(rng.integers(5, T - 5))
        o = c // 5
        logits = np.full((T, len(CLASSES)), -np.inf)  # restricted to the object's actions: exact zeros
        logits[:, 5 * o:5 * o + 5] = rng.normal(size=(T, 5))
        logits[:, c] += np.linspace(-1, 4, T)
        p = np.exp(logits - logits.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        ft = np.clip(0.5 + 0.4 * np.sin(np.arange(T)[:, None] / 5 + np.arange(4)), 0, 1)
        f = np.clip(ft + rng.normal(0, 0.05, ft.shape), 0, 1) if forces else None
        preds.append(SequencePrediction(f"s{i}", p, c, CLASSES, touch_frame=touch, forces=f,
                                        forces_true=ft if forces else None,
                                        meta={"subject": "s1", "object": CLASSES[c].split("/")[0]}))
    return preds


@pytest.fixture(scope="module")
def metrics():
    return evaluate(make_preds())


def test_render_report_tables(metrics):
    md = render_report(metrics, "LSTM fold 1", config_text="model: lstm\n")
    assert md.startswith("# LSTM fold 1")
    for row in ("| cup/drink |", "| sponge/scratch |", "| **Avg.** |", "| Object/Action | Video acc. |",
                "| Object | -10 frames | 0 frames | +10 frames | +25 frames |", "| **All** |",
                "|  | Ring | Middle | Pointer | Thumb |", "| Avg. | ", "| cup | drink: ",
                "## Early prediction", "| Earliness |", "```\nmodel: lstm\n```"):
        assert row in md, row
    avg = next(line for line in md.splitlines() if line.startswith("| **Avg.** | ") and "%" in line)
    assert f"{100 * metrics['acc_video_macro']:.1f}%" in avg


def test_render_report_without_forces_and_aggregate():
    m = evaluate(make_preds(forces=False))
    md = render_report(m, "no forces")
    assert "Force" not in md
    ag = aggregate([m, evaluate(make_preds(1, forces=False))])
    md = render_report(ag, "mean")
    assert "Mean over 2 folds" in md and " ± " in md
    assert "| Sequences (all folds) | 40 |" in md


def test_compare_runs_paper_table(metrics):
    other = evaluate(make_preds(1, forces=False))
    md = compare_runs([("SVM", other), ("LSTM VGG16", metrics)])
    assert "| Object/Action | SVM | LSTM VGG16 |" in md
    row = next(line for line in md.splitlines() if line.startswith("| cup/pound |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"{100 * other['per_action']['cup/pound']['acc_video']:.1f}%"
    assert cells[2] == f"{100 * metrics['per_action']['cup/pound']['acc_video']:.1f}%"
    assert "| **Avg.** |" in md and "| +25 frames |" in md
    force_row = next(line for line in md.splitlines() if line.startswith("| MAE ring |"))
    assert "–" in force_row  # the SVM run has no forces


@pytest.mark.slow
def test_plots_written(tmp_path, metrics):
    from manipred.evaluation import plot_all

    preds = make_preds()
    paths = plot_all(preds, evaluate(preds, EvalConfig(curve_points_before=10, curve_points_after=20)), tmp_path)
    names = sorted(p.name for p in paths)
    assert names == ["acc_at_touch.png", "acc_curves.png", "confusion.png", "decision_curve.png",
                     "entropy_curves.png", "force_traces.png"]
    for p in paths:
        assert p.stat().st_size > 1000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == names  # no temp files left
    # an aggregate (no predictions) still plots, without force traces
    ag = aggregate([metrics, metrics])
    assert len(plot_all(None, ag, tmp_path / "agg")) == 5
    # a force-only model: force traces only, no (empty) action figures
    force_only = [SequencePrediction(**{**vars(p), "probs": np.full_like(p.probs, 1 / p.probs.shape[1]), "target": -1})
                  for p in preds]  # what a model without an action head emits
    m = evaluate(force_only)
    assert m["acc_frame"] is None
    assert [q.name for q in plot_all(force_only, m, tmp_path / "force")] == ["force_traces.png"]
    # rerun into a folder that held an action model's figures: those are not left behind, stale
    assert [q.name for q in plot_all(force_only, m, tmp_path)] == ["force_traces.png"]
    assert sorted(f.name for f in tmp_path.iterdir() if f.is_file()) == ["force_traces.png"]


def test_force_trace_labels_come_from_meta_for_force_only_models():
    from manipred.evaluation.plots import _true_label

    p = make_preds()[0]
    assert _true_label(p) == p.class_names[p.target]
    q = SequencePrediction(**{**vars(p), "target": -1, "meta": {"object": "cup", "action": "pour"}})
    assert _true_label(q) == "cup/pour"
    assert _true_label(SequencePrediction(**{**vars(p), "target": -1, "meta": {}})) is None


def test_compare_figure_puts_entropy_and_decision_curves_on_their_own_panels(metrics):
    """``manipred report --plot``: the entropy lines and the accuracy-earliness curves each have their own
    panel (no panel left empty), and a run has the same colour on every panel."""
    from manipred.evaluation.plots import compare_figure

    other = evaluate(make_preds(1, forces=False))
    assert other["decision_curve"].get("acc") and metrics["decision_curve"].get("acc")
    fig = compare_figure([("A", metrics), ("B", other)])
    by_title = {ax.get_title(): ax for ax in fig.axes}
    assert all(ax.get_lines() for ax in fig.axes)  # nothing drawn on the wrong panel, leaving one empty
    entropy, decision = by_title["prediction entropy (all sequences)"], by_title["accuracy vs earliness (★ tuned)"]

    def runs_lines(ax):  # the runs' lines, not the touch marker or the stars
        return [line for line in ax.get_lines() if not line.get_label().startswith("_") and line.get_marker() != "*"]

    assert [line.get_label() for line in runs_lines(entropy)] == ["A", "B"]
    assert all(line.get_xdata()[0] == -1.0 for line in runs_lines(entropy))  # touch-aligned time, not earliness
    assert [line.get_label() for line in runs_lines(decision)] == ["A", "B"]
    colour = {line.get_label(): line.get_color() for line in runs_lines(by_title["all sequences"])}
    for ax in (entropy, decision):
        for line in runs_lines(ax):
            assert line.get_color() == colour[line.get_label()]
    stars = [line for line in decision.get_lines() if line.get_marker() == "*"]
    assert [s.get_color() for s in stars] == [colour["A"], colour["B"]]
