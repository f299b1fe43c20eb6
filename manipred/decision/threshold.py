"""``threshold``: commit when a (calibrated) confidence stays above a threshold for k frames, after at least
``min_frames`` frames (the time gate); all three tuned on training data."""
from __future__ import annotations

from typing import Any, Literal

import numpy as np

from manipred.decision.base import DecisionRule
from manipred.core.errors import ConfigError
from manipred.core.registry import register

CONFIDENCES = ("top", "margin", "entropy")
K_GRID = (1, 2, 3, 5, 8)
QUANTILES = np.linspace(0.0, 0.995, 40)
GATE_FRACTIONS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)  # of the median training length (tuned in frames)


def entropy(probs: np.ndarray) -> np.ndarray:
    """Per-row Shannon entropy in nats, with ``0 log 0 = 0`` (exact zeros from baselines are fine)."""
    p = np.clip(np.asarray(probs, dtype=np.float64), 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0).sum(-1)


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
    return 1.0 - entropy(probs) / np.log(np.maximum((probs > 0).sum(1), 2))


def grid(rule, preds: list, ks: tuple[int, ...]) -> list[dict[str, Any]]:
    """The (k, threshold, min_frames) candidates of a streak rule, for the parameters it leaves ``None``:
    thresholds at quantiles 0..99.5 % of the tuning frames' confidences (rounded to 1e-4) plus 1.01 (never
    commit: decide on the last frame); time gates at ``GATE_FRACTIONS`` of the median tuning length, in frames."""
    kk = [rule.k] if rule.k is not None else list(ks)
    ths, gates = [rule.threshold], [rule.min_frames]
    if rule.threshold is None:
        conf = np.concatenate([rule.scores(p.probs)[1][p.mask] for p in preds]) if preds else np.zeros(0)
        ths = [float(q) for q in np.unique(np.round(np.quantile(conf, QUANTILES), 4))] + [1.01] if conf.size else [0.5]
    if rule.min_frames is None:
        t_ref = float(np.median([p.n_frames for p in preds])) if preds else 0.0
        gates = sorted({int(round(f * t_ref)) for f in GATE_FRACTIONS})
    return [{"k": k, "threshold": th, "min_frames": g} for k in kk for th in ths for g in gates]


@register("decision", "threshold")
class ThresholdRule(DecisionRule):
    """Commit when the confidence is >= threshold for k frames, after min_frames; all three tuned on training data."""

    name = "threshold"
    tunable = ("k", "threshold", "min_frames")

    def __init__(self, confidence: Literal["top", "margin", "entropy"] = "top", k: int | None = None,
                 threshold: float | None = None, temperature: float = 1.0, min_frames: int | None = None) -> None:
        if confidence not in CONFIDENCES:
            raise ConfigError(f"decision rule threshold: confidence {confidence!r}, expected one of "
                              f"{', '.join(CONFIDENCES)}")
        super().__init__(k, threshold, temperature, min_frames)
        self.kind = confidence

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        return confidence_of(probs, self.kind)

    def params(self) -> dict[str, Any]:
        return {"confidence": self.kind, **super().params()}

    def candidates(self, preds: list) -> list[dict[str, Any]]:
        return grid(self, preds, K_GRID)
