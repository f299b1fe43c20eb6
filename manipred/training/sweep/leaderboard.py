"""The leaderboard: trials sorted by the metric (pruned ones after, failed ones last), as CSV (full dotted names)
and markdown."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from manipred.core.io import write_text
from manipred.training.sweep.spec import MAIN_METRICS
from manipred.training.sweep.trial import Trial, fmt_value, short_names


def _sorted(trials: list[Trial], goal: str) -> list[Trial]:
    sign = -1.0 if goal == "maximize" else 1.0
    rank = {"done": 0, "pruned": 1}
    return sorted(trials, key=lambda t: (rank.get(t.status, 2), t.metric is None,
                                         sign * t.metric if t.metric is not None else 0.0, t.number or 0))


def _metric_columns(trials: list[Trial], metric: str) -> list[str]:
    cols = [k for k in MAIN_METRICS if k != "force_mae" or any("force_mae" in t.metrics for t in trials)]
    cols = cols if metric in cols else [metric, *cols]
    if any(f"{metric}_std" in t.metrics for t in trials):
        cols.insert(cols.index(metric) + 1, f"{metric}_std")
    return cols


def leaderboard(trials: list[Trial], keys: list[str], metric: str, goal: str) -> tuple[str, str, list[str]]:
    """(csv text, markdown text, markdown lines of the table) -- sorted by ``metric``, failed trials last."""
    rows = _sorted(trials, goal)
    mcols = _metric_columns(trials, metric)
    names = short_names(keys) if keys else {}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", *keys, *mcols, "status", "error"])
    for i, t in enumerate(rows, 1):
        w.writerow([i, t.id, *[json.dumps(t.params.get(k)) if isinstance(t.params.get(k), (list, dict))
                               else t.params.get(k) for k in keys],
                    *["" if t.metrics.get(c) is None else t.metrics[c] for c in mcols], t.status, t.error or ""])
    head = ["rank", "trial", *[names[k] for k in keys], *[f"**{c}**" if c == metric else c for c in mcols], "status"]
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, t in enumerate(rows, 1):
        cells = [str(i), f"`{t.id}`", *[fmt_value(t.params.get(k)).replace("|", "\\|") for k in keys],
                 *["" if t.metrics.get(c) is None else f"{t.metrics[c]:.3f}" for c in mcols],
                 t.status if not t.error else f"{t.status}: {t.error}".replace("|", "\\|")]
        table.append("| " + " | ".join(cells) + " |")
    return buf.getvalue(), "\n".join(table) + "\n", table


def metric_text(t: Trial, metric: str) -> str:
    shown = [f"{k}={t.metrics[k]:.3f}" for k in dict.fromkeys([metric, *MAIN_METRICS]) if k in t.metrics]
    return (" " + " ".join(shown)) if shown else f" ({metric} not in metrics.json)"


def write_leaderboard(out: Path, trials: list[Trial], keys: list[str], metric: str, goal: str) -> list[str]:
    csv_text, md, table = leaderboard(trials, keys, metric, goal)
    write_text(out / "leaderboard.csv", csv_text)
    write_text(out / "leaderboard.md", f"# Sweep {out.name}: {metric} ({goal})\n\n{md}")
    return table
