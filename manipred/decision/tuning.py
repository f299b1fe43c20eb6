"""Tuning a decision rule on training predictions only (out-of-fold predictions of inner-fold models, never a
test sequence: ``tests/test_decision_fit.py``): temperature, the rule's learnt part (``rule.fit``), then every
``rule.candidates`` setting. ``select: conservative`` keeps, of the candidates near the best, the latest: the
inner models train on less data than the final one, the objective is noisy on small training sets, and a later
decision fails more gracefully. Ties keep the first candidate, so the result is deterministic.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from manipred.decision.base import DecisionRule
from manipred.decision.calibration import fit_temperature
from manipred.decision.outcomes import Precomputed, hm, scorable, summary_of
from manipred.core.errors import ConfigError, DataError


@dataclass(frozen=True)
class TuningConfig:
    """How ``manipred fit`` tunes the decision rule on the training fold (the ``tuning:`` config section).

    k_inner: inner folds over the training fold; each inner model predicts the sequences it did not train on.
    objective: ``hm`` (maximise the harmonic mean of accuracy and 1 − earliness) or ``cost`` (minimise
        ``alpha·(1 − acc) + (1 − alpha)·earliness``).
    alpha: weight of the error in ``cost`` (0..1).
    calibration: ``none``, or ``temperature`` (fitted on the inner predictions, used by the rule's confidence).
    max_epochs: epochs of the inner models (default: the outer trainer's ``max_epochs``).
    select: ``conservative`` (of the candidates within ``tolerance`` standard errors of the best, the one
        deciding latest) or ``best``.
    tolerance: for ``select: conservative``, in bootstrap standard errors of the best objective (>= 0).
    """

    k_inner: int = 3
    objective: Literal["hm", "cost"] = "hm"
    alpha: float = 0.5
    calibration: Literal["none", "temperature"] = "none"
    max_epochs: int | None = None
    select: Literal["conservative", "best"] = "conservative"
    tolerance: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.k_inner, bool) or not isinstance(self.k_inner, int) or self.k_inner < 2:
            raise ConfigError(f"tuning.k_inner must be an integer >= 2, got {self.k_inner!r}")
        for name, choices in (("objective", ("hm", "cost")), ("calibration", ("none", "temperature")),
                              ("select", ("conservative", "best"))):
            if getattr(self, name) not in choices:
                raise ConfigError(f"tuning.{name} {getattr(self, name)!r}: expected {choices[0]!r} or {choices[1]!r}")
        if not 0.0 <= float(self.alpha) <= 1.0:
            raise ConfigError(f"tuning.alpha must be in [0, 1], got {self.alpha!r}")
        if self.max_epochs is not None and (not isinstance(self.max_epochs, int) or self.max_epochs < 1):
            raise ConfigError(f"tuning.max_epochs must be an integer >= 1, got {self.max_epochs!r}")
        if not float(self.tolerance) >= 0.0:
            raise ConfigError(f"tuning.tolerance must be a number >= 0, got {self.tolerance!r}")

    def score_of(self, acc, earliness):
        """The objective of (arrays of) mean accuracy and mean earliness; higher is better."""
        if self.objective == "hm":
            return np.vectorize(hm, otypes=[float])(acc, earliness)
        return -(self.alpha * (1.0 - np.asarray(acc, float)) + (1.0 - self.alpha) * np.asarray(earliness, float))


N_BOOT = 200  # bootstrap resamples of the tuning sequences for the standard error of ``select: conservative``


def tune(rule: DecisionRule, preds: list, cfg: TuningConfig = TuningConfig()) -> tuple[DecisionRule, dict]:
    """The tuned rule and a plain-JSON record of the tuning (stored in the checkpoint beside the rule)."""
    preds = scorable(preds)
    if not preds:
        raise DataError("decision tuning: no labelled training prediction to tune on")
    temperature = fit_temperature(preds) if cfg.calibration == "temperature" else rule.temperature
    rule = rule.with_params(temperature=temperature).fit(preds)
    pre = Precomputed(rule, preds)
    cands = rule.candidates(preds)
    rules = [rule.with_params(**c) for c in cands]
    outs = [pre.arrays(r) for r in rules]
    scores = np.array([float(cfg.score_of(c.mean(), e.mean())) for c, e, _ in outs])
    best = int(np.argmax(scores))  # the first of equal scores
    pick, se = best, None
    if cfg.select == "conservative" and len(cands) > 1:
        rows = np.random.default_rng(0).integers(0, len(preds), (N_BOOT, len(preds)))
        c, e, _ = outs[best]
        se = float(np.std(cfg.score_of(c[rows].mean(1), e[rows].mean(1))))
        near = np.flatnonzero(scores >= scores[best] - cfg.tolerance * se - 1e-12)
        late = np.array([outs[i][1].mean() for i in near])
        pick = int(near[int(np.argmax(late >= late.max() - 1e-12))])
    s = summary_of(*outs[pick])
    info = {**asdict(cfg), "temperature": temperature, "n_sequences": len(preds), "n_candidates": len(cands),
            "on_tuning_data": s, "best_on_tuning_data": summary_of(*outs[best]), "standard_error": se}
    return rules[pick], info
