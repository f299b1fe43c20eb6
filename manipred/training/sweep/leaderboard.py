"""The leaderboard: trials sorted by the metric, pruned ones next, failed ones last; as CSV (full dotted
names) and markdown (short names)."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from manipred.core.io import write_text
from manipred.training.sweep.spec import MAIN_METRICS
from manipred.training.sweep.trial import Trial, fmt_value, short_names


def _columns(trials: list[Trial], metric: str) -> list[str]:
    cols = [k for k in MAIN_METRICS if k != "force_mae" or any("force_mae" in t.metrics for t in trials)]
    cols = cols if metric in cols else [metric, *cols]
    if any(f"{metric}_std" in t.metrics for t in trials):
        cols.insert(cols.index(metric) + 1, f"{metric}_std")
    return cols


def write_leaderboard(out: Path, trials: list[Trial], keys: list[str], metric: str, goal: str) -> list[str]:
    """Writes leaderboard.csv and leaderboard.md; returns the markdown table's lines."""
    sign = -1.0 if goal == "maximize" else 1.0
    rows = sorted(trials, key=lambda t: ({"done": 0, "pruned": 1}.get(t.status, 2), t.metric is None,
                                         sign * (t.metric or 0.0), t.number or 0))
    cols, names = _columns(trials, metric), short_names(keys)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", *keys, *cols, "status", "error"])
    head = ["rank", "trial", *[names[k] for k in keys], *[f"**{c}**" if c == metric else c for c in cols], "status"]
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, t in enumerate(rows, 1):
        values = [t.params.get(k) for k in keys]
        scores = [t.metrics.get(c) for c in cols]
        w.writerow([i, t.id, *[json.dumps(v) if isinstance(v, (list, dict)) else v for v in values],
                    *["" if s is None else s for s in scores], t.status, t.error or ""])
        cells = [str(i), f"`{t.id}`", *[fmt_value(v).replace("|", "\\|") for v in values],
                 *["" if s is None else f"{s:.3f}" for s in scores],
                 t.status if not t.error else f"{t.status}: {t.error}".replace("|", "\\|")]
        table.append("| " + " | ".join(cells) + " |")
    write_text(out / "leaderboard.csv", buf.getvalue())
    write_text(out / "leaderboard.md", f"# Sweep {out.name}: {metric} ({goal})\n\n" + "\n".join(table) + "\n")
    return table
