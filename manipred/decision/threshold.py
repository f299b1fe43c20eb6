"""``threshold``: commit when a (calibrated) confidence stays above a threshold for k frames, after at least
``min_frames`` frames (the time gate); all three tuned on training data."""
from __future__ import annotations

from typing import Any, Literal

import numpy as np

from manipred.decision.base import DecisionRule, _check_float, _check_int
from manipred.core.registry import register

CONFIDENCES = ("top", "margin", "entropy")
K_GRID = (1, 2, 3, 5, 8)
QUANTILES = np.linspace(0.0, 0.995, 40)
GATE_FRACTIONS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)  # of the median training length (tuned in frames)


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


def gate_candidates(preds: list) -> list[int]:
    """Time gates (``min_frames``) the tuner tries: ``GATE_FRACTIONS`` of the median length of the tuning
    sequences, rounded to whole frames, duplicates dropped (so the gate is in frames, as streaming needs)."""
    if not preds:
        return [0]
    t_ref = float(np.median([p.n_frames for p in preds]))
    return sorted({int(round(f * t_ref)) for f in GATE_FRACTIONS})


def grid(rule, preds: list, ks: tuple[int, ...]) -> list[dict[str, Any]]:
    """The (k, threshold, min_frames) candidates of a streak rule: only the parameters it leaves ``None``."""
    conf = np.concatenate([rule.scores(p.probs)[1][p.mask] for p in preds]) if preds else np.zeros(0)
    kk = [rule.k] if rule.k is not None else list(ks)
    ths = [rule.threshold] if rule.threshold is not None else threshold_candidates(conf)
    gates = [rule.min_frames] if rule.min_frames is not None else gate_candidates(preds)
    return [{"k": k, "threshold": th, "min_frames": g} for k in kk for th in ths for g in gates]


@register("decision", "threshold")
class ThresholdRule(DecisionRule):
    """Commit when the confidence (top | margin | entropy) is >= threshold for k frames and at least min_frames
    frames have been seen; k, threshold and min_frames tuned on training data (a spec giving k and threshold but
    no min_frames, e.g. a checkpoint from before the time gate, has no gate: min_frames 0)."""

    name = "threshold"
    tunable = ("k", "threshold", "min_frames")
    curve_param = "threshold"

    def __init__(self, confidence: Literal["top", "margin", "entropy"] = "top", k: int | None = None,
                 threshold: float | None = None, temperature: float = 1.0, min_frames: int | None = None) -> None:
        from manipred.core.errors import ConfigError

        if confidence not in CONFIDENCES:
            raise ConfigError(f"decision rule threshold: confidence {confidence!r}, expected one of "
                              f"{', '.join(CONFIDENCES)}")
        super().__init__(None if k is None else _check_int("k", k),
                         None if threshold is None else _check_float("threshold", threshold, 0.0, 1.01), temperature,
                         0 if min_frames is None and k is not None and threshold is not None else min_frames)
        self.kind = confidence

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        return confidence_of(probs, self.kind)

    def params(self) -> dict[str, Any]:
        return {"confidence": self.kind, **super().params()}

    def candidates(self, preds: list) -> list[dict[str, Any]]:
        return grid(self, preds, K_GRID)
