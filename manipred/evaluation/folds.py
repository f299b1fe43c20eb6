"""Combining per-fold ``evaluate`` dicts into their mean (and ``std``) over folds."""
from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from manipred.core.errors import DataError
from manipred.evaluation.sequences import plain


_SUMMED = ("n_sequences", "n_sequences_labelled", "n_sequences_empty", "n_frames", "n_sequences_touch_known")
# a fold's interval is not an interval of the mean over folds: crossval computes that from all folds'
# predictions (``manipred.evaluation.stats.crossval_ci95``)
_NOT_AVERAGED = ("ci95", "ci95_method")


def aggregate(fold_metrics: list[dict]) -> dict:
    """Per-fold ``evaluate`` dicts combined into one of the same structure (so reports and plots take it): every
    number, list element and matrix cell the mean over the folds that have it (``None``, missing keys skipped),
    ``std`` the same tree with the population std; lists of different shapes give ``None``, other leaves are kept
    when equal. ``totals``: sums of the top-level counts. A mean of ratios, as the paper averages its rounds."""
    if not fold_metrics:
        raise DataError("aggregate: no fold metrics given")
    fold_metrics = [{k: v for k, v in m.items() if k not in _NOT_AVERAGED} for m in fold_metrics]
    totals = {k: int(sum(m.get(k) or 0 for m in fold_metrics)) for k in _SUMMED}
    return plain({**_agg(fold_metrics, np.mean), "std": _agg(fold_metrics, np.std), "n_folds": len(fold_metrics),
                  "totals": totals})


def _is_num(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float, np.number)) and not isinstance(v, bool))


def _agg(vals: list[Any], fn) -> Any:
    present = [v for v in vals if v is not None]
    if not present:
        return None
    if all(isinstance(v, dict) for v in present):
        keys = dict.fromkeys(k for v in present for k in v)
        return {k: _agg([v[k] for v in present if k in v], fn) for k in keys}
    if all(_is_num(v) for v in present):
        return float(fn(np.asarray(present, dtype=np.float64)))
    if all(isinstance(v, list) for v in present):
        try:
            arr = np.asarray([np.asarray(v, dtype=np.float64) for v in present])  # None -> nan
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.dtype != object and arr.ndim >= 2:
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                r = np.nanmean(arr, 0) if fn is np.mean else np.nanstd(arr, 0)
            return r.tolist()
    return present[0] if all(v == present[0] for v in present) else None

