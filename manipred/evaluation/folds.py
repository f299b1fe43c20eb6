"""Combining per-fold ``evaluate`` dicts into their mean (and ``std``) over folds."""
from __future__ import annotations

from typing import Any

import numpy as np

from manipred.core.errors import DataError
from manipred.evaluation.sequences import plain


_SUMMED = ("n_sequences", "n_sequences_labelled", "n_sequences_empty", "n_frames", "n_sequences_touch_known")
# a fold's interval is not an interval of the mean over folds: crossval computes that from all folds'
# predictions (``manipred.evaluation.stats.crossval_ci95``)
_NOT_AVERAGED = ("ci95", "ci95_method")


def aggregate(fold_metrics: list[dict]) -> dict:
    """Combine per-fold ``evaluate`` dicts (e.g. the five leave-one-subject-out rounds).

    The result has the structure of one fold's dict with every number (scalar, curve point, matrix cell)
    replaced by its mean over the folds that have it (``None`` = not computable is skipped; a key missing
    from a fold is skipped too), so ``render_report`` / plots accept it unchanged. ``std`` mirrors the same
    tree with the population standard deviation (ddof = 0) over folds. Lists are averaged element-wise when
    all folds give the same shape (else ``None``); non-numeric leaves (class names, units) are kept when equal
    across folds. Counts are averaged like everything else (per-fold mean); ``totals`` gives the sums of the
    top-level counts and ``n_folds`` the number of folds. The folds' ``ci95`` are left out. Note a mean of
    ratios: e.g. ``acc_video`` is the mean of the folds' accuracies, as in the paper ("all results were
    averaged over the five rounds").
    """
    if not fold_metrics:
        raise DataError("aggregate: no fold metrics given")
    fold_metrics = [{k: v for k, v in m.items() if k not in _NOT_AVERAGED} for m in fold_metrics]
    mean = _agg(fold_metrics, np.mean)
    std = _agg(fold_metrics, np.std)
    mean = mean if isinstance(mean, dict) else {}
    mean["std"] = std
    mean["n_folds"] = len(fold_metrics)
    mean["totals"] = {k: int(sum(m.get(k) or 0 for m in fold_metrics)) for k in _SUMMED}
    return plain(mean)


def _is_num(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float, np.number)) and not isinstance(v, bool))


def _agg(vals: list[Any], fn) -> Any:
    present = [v for v in vals if v is not None]
    if not present:
        return None
    if all(isinstance(v, dict) for v in present):
        keys: list[str] = []
        for v in present:
            keys += [k for k in v if k not in keys]
        return {k: _agg([v[k] for v in present if k in v], fn) for k in keys}
    if all(_is_num(v) for v in present):
        a = np.asarray(present, dtype=np.float64)
        return float(fn(a))
    if all(isinstance(v, list) for v in present):
        try:
            arr = np.asarray([np.asarray(v, dtype=np.float64) for v in present])  # None -> nan
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.dtype != object and arr.ndim >= 2:
            with np.errstate(invalid="ignore"), _quiet():
                r = np.nanmean(arr, 0) if fn is np.mean else np.nanstd(arr, 0)
            return r.tolist()
        if all(v == present[0] for v in present):
            return present[0]
        return None
    return present[0] if all(v == present[0] for v in present) else None


class _quiet:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *a):
        return self._w.__exit__(*a)
