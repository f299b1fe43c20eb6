"""``threshold``: commit when a (calibrated) confidence stays above a threshold for k frames; both tuned."""
from __future__ import annotations

from typing import Any, Literal

import numpy as np

from manipred.decision.base import DecisionRule, _check_float, _check_int
from manipred.registry import register

CONFIDENCES = ("top", "margin", "entropy")
K_GRID = (1, 2, 3, 5, 8)
QUANTILES = np.linspace(0.0, 0.995, 40)


def confidence_of(probs: np.ndarray, kind: str) -> np.ndarray:
    """Per-row confidence of probabilities ``probs`` (n×C): ``top`` = max p; ``margin`` = p(1) − p(2) (top
    minus runner-up); ``entropy`` = 1 − H(p) / log(m), m = classes with p > 0 in the row (at least 2), so
    classes another object's mask set to exactly zero do not count."""
    probs = np.asarray(probs, dtype=np.float64)
    if kind == "top":
        return probs.max(1)
    if kind == "margin":
        if probs.shape[1] < 2:
            return np.ones(len(probs))
        two = np.sort(probs, axis=1)[:, -2:]
        return two[:, 1] - two[:, 0]
    p = np.clip(probs, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0).sum(1)
    m = np.maximum((p > 0).sum(1), 2)
    return 1.0 - h / np.log(m)


def threshold_candidates(conf: np.ndarray) -> list[float]:
    """Thresholds the tuner tries: quantiles 0 .. 99.5 % of the tuning frames' confidences (rounded to 1e-4,
    duplicates dropped), plus 1.01 (never commit: decide on the last frame)."""
    if conf.size == 0:
        return [0.5]
    qs = np.unique(np.round(np.quantile(conf, QUANTILES), 4))
    return [float(q) for q in qs] + [1.01]


@register("decision", "threshold")
class ThresholdRule(DecisionRule):
    """Commit when the confidence (top | margin | entropy) is >= threshold for k frames; threshold and k tuned on training data."""

    name = "threshold"
    tunable = ("k", "threshold")
    curve_param = "threshold"

    def __init__(self, confidence: Literal["top", "margin", "entropy"] = "top", k: int | None = None,
                 threshold: float | None = None, temperature: float = 1.0) -> None:
        from manipred.errors import ConfigError

        if confidence not in CONFIDENCES:
            raise ConfigError(f"decision rule threshold: confidence {confidence!r}, expected one of "
                              f"{', '.join(CONFIDENCES)}")
        super().__init__(None if k is None else _check_int("k", k),
                         None if threshold is None else _check_float("threshold", threshold, 0.0, 1.01), temperature)
        self.kind = confidence

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        return confidence_of(probs, self.kind)

    def params(self) -> dict[str, Any]:
        return {"confidence": self.kind, **super().params()}

    def candidates(self, preds: list) -> list[dict[str, Any]]:
        conf = np.concatenate([self.scores(p.probs)[1][p.mask] for p in preds]) if preds else np.zeros(0)
        ks = [self.k] if self.k is not None else list(K_GRID)
        ths = [self.threshold] if self.threshold is not None else threshold_candidates(conf)
        return [{"k": k, "threshold": th} for k in ks for th in ths]
