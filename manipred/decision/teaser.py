"""``teaser``: a two-tier rule after TEASER (Schäfer & Leser 2020). A logistic regression, fitted on out-of-fold
training predictions, reads top probability, margin, 1 − normalised entropy and elapsed time ``min(t / t_ref,
1)`` (``t_ref``, the median training length, is a constant: causal) and gives the probability that the model's
label is right; ``k`` (TEASER's v) accepts in a row commit. One classifier with elapsed time as a feature
stands for TEASER's one per snapshot length, as our sequences differ in length.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from manipred.decision.base import DecisionRule, _check_float, scale_temperature
from manipred.decision.outcomes import scorable
from manipred.decision.threshold import confidence_of, grid
from manipred.core.errors import ConfigError, DataError
from manipred.core.registry import register

V_GRID = (1, 2, 3, 5)
FEATURES = ("top", "margin", "entropy", "elapsed")


def features(probs: np.ndarray, t0: int, t_ref: float) -> np.ndarray:
    """n×4 second-tier features of rows ``probs`` (frames ``t0 ..``)."""
    elapsed = np.minimum((t0 + np.arange(len(probs)) + 1) / max(t_ref, 1.0), 1.0)
    return np.stack([confidence_of(probs, "top"), confidence_of(probs, "margin"),
                     confidence_of(probs, "entropy"), elapsed], 1)


@register("decision", "teaser")
class TeaserRule(DecisionRule):
    """Two-tier: a logistic regression on probability features says when the model is reliable."""

    name = "teaser"
    tunable = ("k", "threshold", "min_frames", "weights")

    def __init__(self, k: int | None = None, threshold: float | None = None, weights: list[float] | None = None,
                 bias: float = 0.0, mean: list[float] | None = None, scale: list[float] | None = None,
                 t_ref: float = 1.0, C: float = 1.0, temperature: float = 1.0, min_frames: int | None = None) -> None:
        super().__init__(k, threshold, temperature, min_frames)
        n = len(FEATURES)
        for name, v in (("weights", weights), ("mean", mean), ("scale", scale)):
            if v is not None and len(v) != n:
                raise ConfigError(f"decision rule teaser: {name} needs {n} values ({', '.join(FEATURES)}), got {v!r}")
        self.weights = None if weights is None else [float(w) for w in weights]
        self.bias = float(bias)
        self.mean = [0.0] * n if mean is None else [float(v) for v in mean]
        self.scale = [1.0] * n if scale is None else [float(v) for v in scale]
        self.t_ref = _check_float("t_ref", t_ref, 1.0)
        self.C = _check_float("C", C, 1e-6)

    def params(self) -> dict[str, Any]:
        return {**super().params(), "weights": self.weights, "bias": self.bias, "mean": self.mean,
                "scale": self.scale, "t_ref": self.t_ref, "C": self.C}

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        z = (features(probs, t0, self.t_ref) - np.asarray(self.mean)) / np.asarray(self.scale)
        return 1.0 / (1.0 + np.exp(-(z @ np.asarray(self.weights) + self.bias)))

    def fit(self, preds: list) -> "TeaserRule":
        """Fit the second tier on labelled tuning predictions: target = "the frame's argmax is the true class"."""
        from sklearn.linear_model import LogisticRegression

        seqs = scorable(preds)
        if not seqs:
            raise DataError("decision rule teaser: no labelled tuning sequence to fit the second tier on")
        t_ref = float(np.median([p.n_frames for p in seqs]))
        X = np.concatenate([features(scale_temperature(p.probs, self.temperature), 0, t_ref)[p.mask] for p in seqs])
        y = np.concatenate([(p.probs.argmax(1) == p.target)[p.mask] for p in seqs]).astype(int)
        mean, scale = X.mean(0), X.std(0)
        scale = np.where(scale > 1e-12, scale, 1.0)
        fitted = self.with_params(t_ref=t_ref, mean=mean.tolist(), scale=scale.tolist())
        if y.min() == y.max():  # always right (or always wrong): a constant second tier
            fitted.weights, fitted.bias = [0.0] * len(FEATURES), 10.0 if y[0] else -10.0
            return fitted
        lr = LogisticRegression(C=self.C, max_iter=1000).fit((X - mean) / scale, y)
        fitted.weights, fitted.bias = lr.coef_[0].tolist(), float(lr.intercept_[0])
        return fitted

    def candidates(self, preds: list) -> list[dict[str, Any]]:
        return grid(self, preds, V_GRID)
