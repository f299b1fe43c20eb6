"""Paired differences between two runs over the (fold, seed) units and sequences (seq_id) they share.

Δ = B − A is the mean over the shared units of (B's metric − A's metric) on the unit's shared sequences; its
CI is ``stats``' bootstrap drawing the *same* units and sequences for both runs. p is a two-sided paired
permutation test swapping each sequence's pair of results or not: exact over all 2^N patterns up to
``EXACT_UP_TO`` shared sequences, else ``PERMUTATIONS`` random patterns, (1 + hits) / (1 + draws).
"""
from __future__ import annotations

import itertools

import numpy as np

from manipred.evaluation.sequences import nan_mean
from manipred.evaluation.stats import REPLICATES, SEED, interval, resampled
from manipred.evaluation.units import HEADLINE, Unit, UnitScores, reduce

EXACT_UP_TO = 12
PERMUTATIONS = 5000
ALPHA = 0.05
_TOL = 1e-12  # |Δ*| equal to the observed |Δ| up to rounding counts as reaching it


def shared(a: dict[Unit, UnitScores], b: dict[Unit, UnitScores], metric: str
           ) -> list[tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]]:
    """Per shared unit with shared sequences: (A's parts, B's parts) on those sequences, in A's order."""
    out = []
    for key in a:
        if key not in b or metric not in a[key].parts or metric not in b[key].parts:
            continue
        in_b = set(b[key].ids[metric])
        ids = [s for s in a[key].ids[metric] if s in in_b]
        if ids:
            out.append((a[key].take(metric, ids), b[key].take(metric, ids)))
    return out


def _diff(metric: str, pa: tuple, pb: tuple) -> np.ndarray:
    return np.asarray(reduce(metric, pb), dtype=np.float64) - np.asarray(reduce(metric, pa), dtype=np.float64)


def _swapped(metric: str, pa: tuple, pb: tuple, flips: np.ndarray) -> np.ndarray:
    """Δ of one unit for each row of ``flips`` (R, n): True swaps that sequence's A and B results."""
    def mix(x, y):
        f = flips.reshape(flips.shape + (1,) * (x.ndim - 1))
        return np.where(f, y[None], x[None])
    return _diff(metric, tuple(mix(x, y) for x, y in zip(pa, pb)), tuple(mix(y, x) for x, y in zip(pa, pb)))


def permutation_p(metric: str, pairs: list, observed: float, permutations: int = PERMUTATIONS,
                  seed: int = SEED) -> tuple[float, str]:
    """(two-sided p, how it was computed)."""
    sizes = [len(pa[0]) for pa, _ in pairs]
    n = sum(sizes)
    if n <= EXACT_UP_TO:
        allf = np.array(list(itertools.product((False, True), repeat=n)), bool).reshape(-1, n)
        how = f"exact over all {len(allf)} swap patterns"
    else:
        allf = np.random.default_rng(seed).random((permutations, n)) < 0.5
        how = f"{permutations} random swap patterns"
    cuts = np.cumsum([0] + sizes)
    vals = np.stack([_swapped(metric, pa, pb, allf[:, cuts[i]:cuts[i + 1]]) for i, (pa, pb) in enumerate(pairs)], -1)
    stars = nan_mean(vals, -1)
    hits = int(np.sum(np.abs(stars) >= abs(observed) - _TOL))
    p = hits / len(allf) if n <= EXACT_UP_TO else (1 + hits) / (1 + len(allf))
    return float(p), how


def compare(a: dict[Unit, UnitScores], b: dict[Unit, UnitScores], replicates: int = REPLICATES,
            seed: int = SEED) -> dict:
    """Per headline metric both runs have on shared units: ``a``, ``b`` (their values there), ``delta``,
    ``ci95``, ``p``, ``p_method``, ``n_units``, ``n_sequences``. Empty when they share nothing."""
    out = {}
    for m in HEADLINE:
        pairs = shared(a, b, m)
        if not pairs:
            continue
        va, vb = (np.array([float(reduce(m, pair[j])) for pair in pairs]) for j in (0, 1))
        delta = float(nan_mean(vb - va, -1))
        if np.isnan(delta):
            continue
        reps = resampled(len(pairs), [len(pa[0]) for pa, _ in pairs],
                         lambda i, idx: _diff(m, *(tuple(x[idx] for x in side) for side in pairs[i])),
                         replicates, seed)
        p, how = permutation_p(m, pairs, delta, seed=seed)
        out[m] = {"a": float(nan_mean(va, -1)), "b": float(nan_mean(vb, -1)), "delta": delta,
                  "ci95": interval(reps), "p": p, "p_method": how, "n_units": len(pairs),
                  "n_sequences": int(sum(len(pa[0]) for pa, _ in pairs))}
    return out


def significant(row: dict, alpha: float = ALPHA) -> bool:
    """A difference is declared only when the permutation test gives p < ``alpha`` *and* the bootstrap's 95 % CI
    excludes 0: the permutation test swaps single sequences, the bootstrap also resamples the (fold, seed) units
    they cluster in, so either alone can see a difference the other does not."""
    ci = row.get("ci95")
    return row["p"] < alpha and row["delta"] != 0 and (not ci or ci[0] > 0 or ci[1] < 0)


def verdict(name_a: str, name_b: str, row: dict, alpha: float = ALPHA) -> str:
    """The difference in words (``significant``)."""
    if not significant(row, alpha):
        return "no difference detectable at this size"
    return f"{name_b} > {name_a}" if row["delta"] > 0 else f"{name_b} < {name_a}"
