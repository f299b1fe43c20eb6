"""95 % confidence intervals of the headline metrics (a seeded two-stage bootstrap), and the mean over seeds.

Each replicate draws as many (fold, seed) units as there are, with replacement, then within each drawn unit as
many of its sequences as it has; its value is the mean over the drawn units of the metric recomputed on the
drawn sequences. Order of the draws (the tests redo them with numpy): with U > 1 units, first a (B, U) array
of unit indices; then for each unit in order, one (k, n) array of row indices for the k slots that drew it.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from manipred.core.errors import DataError
from manipred.evaluation.sequences import mean_of, nan_mean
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
    return nan_mean(vals, 1)


def interval(reps: np.ndarray) -> list[float] | None:
    r = reps[~np.isnan(reps)]
    if not r.size:
        return None
    lo, hi = np.percentile(r, [2.5, 97.5])
    return [float(lo), float(hi)]


def ci95(units: dict[Unit, UnitScores], replicates: int = REPLICATES, seed: int = SEED) -> dict:
    """``{"ci95": {metric: [low, high]}, "ci95_method": ...}`` for the headline metrics the units have."""
    us = list(units.values())
    out: dict[str, list[float]] = {}
    for m in HEADLINE:
        have = [u for u in us if u.n(m)]
        if not have:
            continue
        reps = resampled(len(have), [u.n(m) for u in have],
                         lambda i, idx: reduce(m, tuple(p[idx] for p in have[i].parts[m])), replicates, seed)
        ci = interval(reps)
        if ci is not None:
            out[m] = ci
    if len(us) > 1:
        method = f"bootstrap over {len(us)} (fold, seed) units and their sequences, {replicates} replicates"
    else:
        n_seq = sum(max((u.n(m) for m in u.ids), default=0) for u in us)
        method = f"bootstrap over the {n_seq} sequences, {replicates} replicates"
    return {"ci95": out, "ci95_method": method}


def ci95_of_predictions(preds: list, cfg=None, rule=None) -> dict:
    """``ci95`` of one fit's test predictions (units from their meta ``fold`` / ``seed``; usually one)."""
    return ci95({k: unit_scores(g, cfg, rule) for k, g in split_units(preds).items()})


def crossval_ci95(agg: dict, preds: list, fold_metrics: dict | None = None) -> dict:
    """The ``ci95`` keys for a crossval's aggregate ``agg`` from all folds' test predictions, each (fold, seed) unit
    scored with its own fold's settings and rule (``fold_metrics``: fold or (fold, seed) -> metrics.json)."""
    fold_metrics = fold_metrics or {}
    names = [str(k[0] if isinstance(k, tuple) else k) for k in fold_metrics] or list(agg.get("folds") or [])
    loso = bool(names) and all(n.startswith("subject=") for n in names)
    groups: dict[Unit, list] = {}
    for p in preds:
        meta = p.meta or {}
        if "fold" in meta:
            fold = meta["fold"]
        elif loso and meta.get("subject") is not None:
            fold = f"subject={meta['subject']}"
        elif len(names) == 1:
            fold = names[0]
        else:
            raise DataError(f"crossval predictions: sequence {p.seq_id} has no meta 'fold' and the split is "
                            "not leave-one-subject-out, so its fold is unknown")
        groups.setdefault((str(fold), int(meta.get("seed", 0))), []).append(p)
    return ci95({key: unit_scores(group, *settings_of(fold_metrics.get(key) or fold_metrics.get(key[0]) or agg))
                 for key, group in groups.items()})


def seed_summary(unit_metrics: dict[Unit, dict]) -> dict:
    """The seeds axis of metrics.json from per-(fold, seed) metrics dicts: ``n_seeds``, ``per_seed`` (seed ->
    each headline metric's mean over that seed's folds) and, as the headline values, their mean over seeds."""
    if not unit_metrics:
        raise DataError("seed_summary: no (fold, seed) metrics given")
    by_seed: dict[int, list[dict]] = {}
    for (_, seed), m in sorted(unit_metrics.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        by_seed.setdefault(int(seed), []).append(m)
    per_seed = {str(s): {k: mean_of(m.get(k) for m in ms) for k in HEADLINE if any(k in m for m in ms)}
                for s, ms in by_seed.items()}
    keys = [k for k in HEADLINE if any(k in v for v in per_seed.values())]
    return {"n_seeds": len(by_seed), "per_seed": per_seed,
            **{k: mean_of(v.get(k) for v in per_seed.values()) for k in keys}}
