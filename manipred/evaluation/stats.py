"""95 % confidence intervals of the headline metrics, and the mean over seeds.

``ci95``: a two-stage (hierarchical) bootstrap. Each replicate draws as many (fold, seed) units as there are,
with replacement, and within each drawn unit as many of its sequences as it has, with replacement; the
replicate's value is the mean over the drawn units of the metric recomputed on the drawn sequences (the run's
value is the mean over units: ``manipred.evaluation.units``). The interval is the 2.5 / 97.5 percentile of
the replicates. With one unit (a single fit) only sequences are resampled. The generator is seeded (one
fresh ``numpy.random.default_rng(seed)`` per metric), so a run's intervals are reproducible.

Order of the draws (so the tests can redo them with numpy): with U > 1 units, first a (B, U) array of unit
indices; then for each unit in order, one (k, n) array of row indices for the k slots that drew it.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from manipred.core.errors import DataError
from manipred.evaluation.units import (HEADLINE, Unit, UnitScores, reduce, split_units, settings_of,
                                       unit_scores)

REPLICATES = 2000
SEED = 0
_CHUNK = 4_000_000  # values per block of resampled rows: bounds memory for long runs


def resampled(n_units: int, rows: list[int], stat: Callable[[int, np.ndarray], np.ndarray],
              replicates: int = REPLICATES, seed: int = SEED) -> np.ndarray:
    """Replicate values of the two-stage bootstrap: ``stat(u, idx)`` is unit ``u``'s metric on row indices
    ``idx`` (k, n) -> (k,); ``rows[u]`` its number of rows. NaN where no drawn unit gives a value."""
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_units, size=(replicates, n_units)) if n_units > 1 else np.zeros((replicates, 1), int)
    vals = np.full(picks.shape, np.nan)
    for u in range(n_units):
        b, j = np.nonzero(picks == u)
        n = rows[u]
        if not len(b) or not n:
            continue
        idx = rng.integers(0, n, size=(len(b), n))
        step = max(1, _CHUNK // (n * 64))
        vals[b, j] = np.concatenate([stat(u, idx[i:i + step]) for i in range(0, len(b), step)])
    with np.errstate(invalid="ignore"):
        ok = ~np.isnan(vals)
        return np.where(ok.any(1), np.nansum(vals, 1) / np.maximum(ok.sum(1), 1), np.nan)


def interval(reps: np.ndarray) -> list[float] | None:
    r = reps[~np.isnan(reps)]
    if not r.size:
        return None
    lo, hi = np.percentile(r, [2.5, 97.5])
    return [float(lo), float(hi)]


def method_text(n_units: int, n_sequences: int, replicates: int = REPLICATES) -> str:
    if n_units > 1:
        return f"bootstrap over {n_units} (fold, seed) units and their sequences, {replicates} replicates"
    return f"bootstrap over the {n_sequences} sequences, {replicates} replicates"


def ci95(units: dict[Unit, UnitScores], replicates: int = REPLICATES, seed: int = SEED) -> dict:
    """``{"ci95": {metric: [low, high]}, "ci95_method": ...}`` for the headline metrics the units have."""
    us = list(units.values())
    out: dict[str, list[float]] = {}
    for m in HEADLINE:
        if not any(m in u.parts for u in us):
            continue
        have = [u for u in us if u.n(m)]
        if not have:
            continue
        reps = resampled(len(have), [u.n(m) for u in have],
                         lambda i, idx: reduce(m, tuple(p[idx] for p in have[i].parts[m])), replicates, seed)
        ci = interval(reps)
        if ci is not None:
            out[m] = ci
    n_seq = sum(max((u.n(m) for m in u.ids), default=0) for u in us)
    return {"ci95": out, "ci95_method": method_text(len(us), n_seq, replicates)}


def ci95_of_predictions(preds: list, cfg=None, rule=None, fold: str = "") -> dict:
    """``ci95`` of one fit's test predictions (units from their meta ``fold`` / ``seed``; usually one)."""
    return ci95({k: unit_scores(g, cfg, rule) for k, g in split_units(preds, fold).items()})


def crossval_ci95(agg: dict, preds: list, fold_metrics: dict | None = None) -> dict:
    """``ci95`` for a crossval's aggregated metrics ``agg`` from all folds' test predictions. A prediction's fold
    is its meta ``fold``, else (leave-one-subject-out) ``subject=<its subject>``; each unit is scored with its
    fold's decision rule and settings from ``fold_metrics`` (fold name, or (fold, seed), -> that fold's
    metrics.json), else ``agg``'s. Returns the keys to merge into ``agg``."""
    fold_metrics = fold_metrics or {}
    names = [str(k[0] if isinstance(k, tuple) else k) for k in fold_metrics] or list(agg.get("folds") or [])
    loso = bool(names) and all(n.startswith("subject=") for n in names)
    tagged = []
    for p in preds:
        meta = p.meta or {}
        if "fold" not in meta:
            if loso and meta.get("subject") is not None:
                meta = {**meta, "fold": f"subject={meta['subject']}"}
            elif len(names) == 1:
                meta = {**meta, "fold": names[0]}
            else:
                raise DataError(f"crossval predictions: sequence {p.seq_id} has no meta 'fold' and the split is "
                                "not leave-one-subject-out, so its fold is unknown")
        tagged.append((p, meta["fold"]))
    units: dict[Unit, UnitScores] = {}
    groups: dict[Unit, list] = {}
    for p, f in tagged:
        groups.setdefault((str(f), int((p.meta or {}).get("seed", 0))), []).append(p)
    for key, group in groups.items():
        m = fold_metrics.get(key) or fold_metrics.get(key[0]) or agg
        units[key] = unit_scores(group, *settings_of(m))
    return ci95(units)


def seed_summary(unit_metrics: dict[Unit, dict]) -> dict:
    """The seeds axis of metrics.json from per-(fold, seed) metrics dicts: ``n_seeds``, ``per_seed`` (seed ->
    each headline metric's mean over that seed's folds) and, as the headline values, their mean over seeds."""
    if not unit_metrics:
        raise DataError("seed_summary: no (fold, seed) metrics given")
    by_seed: dict[int, list[dict]] = {}
    for (_, seed), m in sorted(unit_metrics.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        by_seed.setdefault(int(seed), []).append(m)

    def mean(vals: list) -> float | None:
        v = [x for x in vals if x is not None]
        return float(np.mean(v)) if v else None

    per_seed = {str(s): {k: mean([m.get(k) for m in ms]) for k in HEADLINE if any(k in m for m in ms)}
                for s, ms in by_seed.items()}
    keys = [k for k in HEADLINE if any(k in v for v in per_seed.values())]
    return {"n_seeds": len(by_seed), "per_seed": per_seed,
            **{k: mean([v.get(k) for v in per_seed.values()]) for k in keys}}
