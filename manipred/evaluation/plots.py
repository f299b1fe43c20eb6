"""PNG figures from ``evaluate`` / ``aggregate`` dicts (and predictions for force traces), through matplotlib's
object API and the Agg canvas (no pyplot, no global backend change), each file written atomically."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from manipred.core.contract import FINGERS, SequencePrediction, class_name, split_class
from manipred.core.io import atomic_path
from manipred.evaluation.report import offset_label

FINGER_COLORS = ("tab:purple", "tab:green", "tab:blue", "tab:red")


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    FigureCanvasAgg(fig)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    return path


def _grid(n: int, w: float = 4.0, h: float = 3.0) -> tuple[Figure, list]:
    cols = min(n, 3)
    rows = max(1, math.ceil(n / cols))
    fig = Figure(figsize=(w * cols, h * rows), layout="constrained")
    return fig, [fig.add_subplot(rows, cols, i + 1) for i in range(n)]


def _arr(v: list) -> np.ndarray:
    return np.asarray(v, dtype=np.float64)  # None -> NaN


def _time_axis(ax, x: np.ndarray, title: str, ylabel: str = "accuracy", ylim: tuple = (-0.03, 1.03)) -> None:
    ax.axvline(0.0, color="k", lw=2)
    ax.set(xlim=(x[0], x[-1]), ylim=ylim, title=title, xlabel="aligned time (touch = 0)", ylabel=ylabel)
    ax.grid(alpha=0.3)


def _empty(path: str | Path, text: str) -> Path:
    fig = Figure(figsize=(4, 2))
    ax = fig.add_subplot(1, 1, 1)
    ax.axis("off")
    ax.text(0.5, 0.5, text, ha="center", va="center")
    return _save(fig, path)


def plot_accuracy_curves(metrics: dict, path: str | Path) -> Path:
    """Accuracy over touch-aligned time, one panel per object, one line per action; the black vertical bar
    is the touching point (the paper's on-going prediction figure)."""
    c = metrics.get("acc_curve") or {}
    per_action = c.get("per_action") or {}
    if not per_action:
        return _empty(path, "no sequence with a touching point")
    x = np.asarray(c["x"])
    by_obj: dict[str, list[str]] = {}
    for a in per_action:
        by_obj.setdefault(split_class(a)[0] or "all", []).append(a)
    fig, axes = _grid(len(by_obj))
    for ax, (obj, acts) in zip(axes, by_obj.items()):
        for a in acts:
            ax.plot(x, _arr(per_action[a]), label=split_class(a)[1], lw=1.6)
        _time_axis(ax, x, obj)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Prediction accuracy over time")
    return _save(fig, path)


def plot_entropy_curves(metrics: dict, path: str | Path) -> Path:
    """Prediction uncertainty (entropy normalised by log(#actions)) over touch-aligned time, one line per object."""
    c = metrics.get("entropy_curve") or {}
    per_obj = c.get("per_object_norm") or {}
    if not per_obj:
        return _empty(path, "no sequence with a touching point")
    x = np.asarray(c["x"])
    fig, (ax,) = _grid(1, 5.5, 3.5)
    for o, v in per_obj.items():
        ax.plot(x, _arr(v), label=o, lw=1.6)
    _time_axis(ax, x, "Prediction uncertainty", "entropy / log(#actions)", (0, None))
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_confusions(metrics: dict, path: str | Path) -> Path:
    """Row-normalised confusion matrix of the video-level predictions, one panel per object; cells show
    the row fraction (counts when all are integer)."""
    conf = metrics.get("confusion") or {}
    if not conf:
        return _empty(path, "no labelled sequence")
    fig, axes = _grid(len(conf), 4.2, 3.8)
    for ax, (obj, c) in zip(axes, conf.items()):
        norm = _arr(c["normalized"])
        mat = np.asarray(c["matrix"], dtype=float)
        labels = [split_class(n)[1] for n in c["classes"]]
        ax.imshow(np.nan_to_num(norm), vmin=0, vmax=1, cmap="Blues")
        for i, j in zip(*np.nonzero(~np.isnan(norm))):
            ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if norm[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(labels)), labels, fontsize=8)
        total = int(mat.sum() + sum(v or 0 for v in c.get("other", [])))
        ax.set(xlabel="predicted", ylabel="true", title=f"{obj} (n={total})")
    fig.suptitle("Confusion matrices (video-level)")
    return _save(fig, path)


def plot_acc_at_touch(metrics: dict, path: str | Path) -> Path:
    """Grouped bars: accuracy per object at each offset from the touching point."""
    at = metrics.get("acc_at_touch") or {}
    per_obj = at.get("per_object") or {}
    if not per_obj:
        return _empty(path, "no sequence with a touching point")
    keys = [str(int(o)) for o in at["offsets"]]
    fig, (ax,) = _grid(1, 6.5, 3.5)
    n = len(keys)
    width = 0.8 / n
    xs = np.arange(len(per_obj))
    for i, k in enumerate(keys):
        ax.bar(xs + (i - (n - 1) / 2) * width, _arr([v.get(k) for v in per_obj.values()]), width,
               label=f"{offset_label(k)} frames")
    ax.set_xticks(xs, list(per_obj))
    ax.set(ylim=(0, 1), ylabel="accuracy", title="Accuracy around the touching point")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def _true_label(p: SequencePrediction) -> str | None:
    """The sequence's true class: from the model's classes, else (a force-only model has none) from its meta."""
    if 0 <= p.target < len(p.class_names):
        return p.class_names[p.target]
    obj, act = p.meta.get("object"), p.meta.get("action")
    return class_name(obj, act) if obj and act else None


def plot_force_traces(preds: list[SequencePrediction], path: str | Path, n: int = 6) -> Path | None:
    """Predicted (upper panel) and true (lower panel) normalised forces of the four fingers, as in the
    paper's force figure, for up to ``n`` sample sequences (the first of each true class, in order, then
    further ones); the vertical bar is the touching point. ``None`` if no sequence has both."""
    with_f = [p for p in preds if p.forces is not None and p.forces_true is not None]
    if not with_f:
        return None
    first: dict[str, SequencePrediction] = {}
    for p in with_f:
        first.setdefault(_true_label(p) or p.seq_id, p)
    chosen = {id(p) for p in first.values()}
    picked = [*first.values(), *(p for p in with_f if id(p) not in chosen)][:n]
    cols = min(len(picked), 3)
    rows = math.ceil(len(picked) / cols)
    fig = Figure(figsize=(4.6 * cols, 3.6 * rows), layout="constrained")
    for k, p in enumerate(picked):
        r, c = divmod(k, cols)
        top = fig.add_subplot(2 * rows, cols, 2 * r * cols + c + 1)
        bot = fig.add_subplot(2 * rows, cols, (2 * r + 1) * cols + c + 1, sharex=top)
        t = np.arange(p.n_frames)
        M = p.forces.shape[1]
        names = FINGERS if M == len(FINGERS) else [f"f{i}" for i in range(M)]
        for ax, data, what in ((top, p.forces, "predicted"), (bot, p.forces_true, "true")):
            for i in range(M):
                ax.plot(t, data[:, i], color=FINGER_COLORS[i % len(FINGER_COLORS)], lw=1.3, label=names[i])
            if 0 <= p.touch_frame < p.n_frames:
                ax.axvline(p.touch_frame, color="k", lw=1)
            ax.set_ylim(-0.05, 1.05)
            ax.set_ylabel(what, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        top.tick_params(labelbottom=False)
        bot.set_xlabel("frame", fontsize=8)
        top.set_title(f"{p.seq_id} ({_true_label(p) or '?'})", fontsize=9)
        if k == 0:
            top.legend(fontsize=6, loc="upper right", ncol=2)
    fig.suptitle("Force estimation: predicted vs ground truth")
    return _save(fig, path)


def _decision_axes(ax, title: str) -> None:
    ax.set(xlim=(0, 1), ylim=(-0.03, 1.03), xlabel="earliness (fraction observed at the decision)",
           ylabel="decision accuracy", title=title)
    ax.grid(alpha=0.3)


def plot_decision_curve(metrics: dict, path: str | Path) -> Path:
    """Decision accuracy vs earliness as the rule's parameter is swept on the test predictions (display only),
    with the tuned operating point (a star), all sequences and one panel per object."""
    c, dec = metrics.get("decision_curve") or {}, metrics.get("decision") or {}
    if not c.get("acc"):
        return _empty(path, "no decision curve")
    panels = [("all sequences", c, dec)] + [(o, v, (dec.get("per_object") or {}).get(o) or {})
                                            for o, v in (c.get("per_object") or {}).items()]
    fig, axes = _grid(len(panels))
    for ax, (title, cur, point) in zip(axes, panels):
        ax.plot(_arr(cur["earliness"]), _arr(cur["acc"]), "-o", ms=3, lw=1.4, label=f"{c.get('param')} swept")
        if point.get("earliness") is not None:
            ax.plot([point["earliness"]], [point["acc"]], "*", ms=13, color="tab:red",
                    label=f"tuned (HM {point.get('hm', 0):.2f})")
        auc = cur.get("auc")
        _decision_axes(ax, f"{title}" + (f" (AUC {auc:.2f})" if auc is not None else ""))
        ax.legend(fontsize=7, loc="lower right")
    rule = dec.get("rule") or {}
    fig.suptitle(f"Accuracy vs earliness: {rule.get('name', 'decision rule')}")
    return _save(fig, path)


def plot_compare(runs: list[tuple[str, dict]], path: str | Path) -> Path | None:
    """Several runs on one figure (``manipred report --plot``), one colour per run on every panel; runs without
    action predictions are left out (``None`` if none is left)."""
    fig = compare_figure(runs)
    return None if fig is None else _save(fig, path)


def compare_figure(runs: list[tuple[str, dict]]) -> Figure | None:
    """The figure of :func:`plot_compare`, not saved."""
    runs = [(n, m) for n, m in runs if m.get("acc_frame") is not None and (m.get("acc_curve") or {}).get("mean")]
    if not runs:
        return None
    color = {name: f"C{i % 10}" for i, (name, _) in enumerate(runs)}
    objects = list(dict.fromkeys(o for _, m in runs for o in (m["acc_curve"].get("per_object") or {})))
    panels = [("all sequences", "mean", None)] + [(o, "per_object", o) for o in objects]
    fig, axes = _grid(len(panels) + 2)
    x0 = np.asarray(runs[0][1]["acc_curve"]["x"])
    for ax, (title, key, obj) in zip(axes, panels):
        for name, m in runs:
            c = m["acc_curve"]
            y = c.get(key) if obj is None else (c.get(key) or {}).get(obj)
            if y:
                ax.plot(np.asarray(c["x"]), _arr(y), label=name, lw=1.6, color=color[name])
        _time_axis(ax, x0, title)
    axes[0].legend(fontsize=7, loc="upper left")
    ax = axes[-2]
    for name, m in runs:
        e = m.get("entropy_curve") or {}
        if e.get("mean_norm"):
            ax.plot(np.asarray(e["x"]), _arr(e["mean_norm"]), label=name, lw=1.6, color=color[name])
    _time_axis(ax, x0, "prediction entropy (all sequences)", "entropy / log(#actions)")
    ax = axes[-1]  # the accuracy-earliness curves (decision rule swept on each run's test predictions)
    for name, m in runs:
        c, dec = m.get("decision_curve") or {}, m.get("decision") or {}
        if c.get("acc"):
            ax.plot(_arr(c["earliness"]), _arr(c["acc"]), lw=1.4, label=name, color=color[name])
            if dec.get("earliness") is not None:
                ax.plot([dec["earliness"]], [dec["acc"]], "*", ms=11, color=color[name])
    _decision_axes(ax, "accuracy vs earliness (★ tuned)")
    fig.suptitle("Prediction accuracy over time, runs compared")
    return fig


FIGURES = ("acc_curves.png", "entropy_curves.png", "confusion.png", "acc_at_touch.png", "decision_curve.png",
           "force_traces.png")


def plot_all(preds: list[SequencePrediction] | None, metrics: dict, out_dir: str | Path) -> list[Path]:
    """Write every figure that applies into ``out_dir`` and remove the others (none is left stale from an earlier
    run); returns the paths written. The action figures need ``acc_frame`` (a force-only model has none), the
    force traces ``preds`` with forces."""
    out = Path(out_dir)
    paths = []
    if metrics.get("acc_frame") is not None:
        paths = [plot_accuracy_curves(metrics, out / "acc_curves.png"),
                 plot_entropy_curves(metrics, out / "entropy_curves.png"),
                 plot_confusions(metrics, out / "confusion.png"),
                 plot_acc_at_touch(metrics, out / "acc_at_touch.png"),
                 plot_decision_curve(metrics, out / "decision_curve.png")]
    if preds:
        f = plot_force_traces(preds, out / "force_traces.png")
        if f is not None:
            paths.append(f)
    clear_figures(out, keep=paths)
    return paths


def clear_figures(out_dir: str | Path, keep: list[Path] = ()) -> None:
    """Remove this module's figures from ``out_dir`` except ``keep``: none is left from an earlier run."""
    for name in FIGURES:
        if Path(out_dir) / name not in keep:
            (Path(out_dir) / name).unlink(missing_ok=True)
