"""Temperature scaling (``p_T ∝ p^(1/T)``) fitted on out-of-fold training predictions: T minimises the mean
NLL of the true class over the valid frames, on a log grid 0.05..20 refined by bounded minimisation."""
from __future__ import annotations

import numpy as np

from manipred.decision.base import scale_temperature
from manipred.decision.outcomes import scorable
from manipred.core.errors import DataError


def nll(P: np.ndarray, y: np.ndarray, temperature: float) -> float:
    q = scale_temperature(P, temperature)[np.arange(len(y)), y]
    return float(-np.log(np.clip(q, 1e-12, None)).mean())


def fit_temperature(preds: list) -> float:
    from scipy.optimize import minimize_scalar

    seqs = scorable(preds)
    if not seqs:
        raise DataError("temperature scaling: no labelled sequence to fit on")
    P = np.concatenate([p.probs[p.mask] for p in seqs])
    y = np.concatenate([np.full(int(p.mask.sum()), p.target) for p in seqs])
    grid = np.exp(np.linspace(np.log(0.05), np.log(20.0), 41))
    losses = [nll(P, y, t) for t in grid]
    i = int(np.argmin(losses))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    r = minimize_scalar(lambda lt: nll(P, y, float(np.exp(lt))), bounds=(np.log(lo), np.log(hi)), method="bounded",
                        options={"xatol": 1e-4})
    best = float(np.exp(r.x))
    return round(best if nll(P, y, best) <= losses[i] else float(grid[i]), 6)
