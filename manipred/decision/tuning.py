"""Tuning a decision rule on training predictions only (out-of-fold predictions of inner-fold models).

``tune(rule, preds, cfg)``: optional temperature scaling (``cfg.calibration``), the rule's learnt part
(``rule.fit``: the TEASER second tier), then every candidate setting of the parameters left ``None``
(``rule.candidates``) is scored on ``preds`` and the best one kept: the highest ``hm``, or the lowest cost
``alpha·(1 − acc) + (1 − alpha)·earliness`` (``objective: cost``); ties keep the first candidate in the rule's
fixed order, so the result is deterministic. ``preds`` must never contain test sequences: the orchestration
(``manipred.inner_cv``) passes the training fold's out-of-fold predictions, and the leakage test in
``tests/test_decision_fit.py`` records what arrives here.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

from manipred.decision.base import DecisionRule
from manipred.decision.calibration import fit_temperature
from manipred.decision.outcomes import Precomputed, scorable, summary
from manipred.errors import ConfigError, DataError


@dataclass(frozen=True)
class TuningConfig:
    """How ``manipred fit`` tunes the decision rule on the training fold (the ``tuning:`` config section).

    k_inner: inner folds over the training fold; each inner model predicts the sequences it did not train on.
    objective: ``hm`` (maximise the harmonic mean of accuracy and 1 − earliness) or ``cost`` (minimise
        ``alpha·(1 − acc) + (1 − alpha)·earliness``).
    alpha: weight of the error in ``cost`` (0..1).
    calibration: ``none``, or ``temperature`` (temperature scaling fitted on the inner predictions, used by
        the rule's confidence).
    max_epochs: epochs of the inner models (default: the outer trainer's ``max_epochs``).
    """

    k_inner: int = 3
    objective: Literal["hm", "cost"] = "hm"
    alpha: float = 0.5
    calibration: Literal["none", "temperature"] = "none"
    max_epochs: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.k_inner, bool) or not isinstance(self.k_inner, int) or self.k_inner < 2:
            raise ConfigError(f"tuning.k_inner must be an integer >= 2, got {self.k_inner!r}")
        if self.objective not in ("hm", "cost"):
            raise ConfigError(f"tuning.objective {self.objective!r}: expected 'hm' or 'cost'")
        if not 0.0 <= float(self.alpha) <= 1.0:
            raise ConfigError(f"tuning.alpha must be in [0, 1], got {self.alpha!r}")
        if self.calibration not in ("none", "temperature"):
            raise ConfigError(f"tuning.calibration {self.calibration!r}: expected 'none' or 'temperature'")
        if self.max_epochs is not None and (not isinstance(self.max_epochs, int) or self.max_epochs < 1):
            raise ConfigError(f"tuning.max_epochs must be an integer >= 1, got {self.max_epochs!r}")

    def score(self, s: dict) -> float:
        """Higher is better."""
        if self.objective == "hm":
            return float(s["hm"])
        return -(self.alpha * (1.0 - s["acc"]) + (1.0 - self.alpha) * s["earliness"])


def tune(rule: DecisionRule, preds: list, cfg: TuningConfig = TuningConfig()) -> tuple[DecisionRule, dict]:
    """The tuned rule and a plain-JSON record of the tuning (stored in the checkpoint beside the rule)."""
    preds = scorable(preds)
    if not preds:
        raise DataError("decision tuning: no labelled training prediction to tune on")
    temperature = fit_temperature(preds) if cfg.calibration == "temperature" else rule.temperature
    rule = rule.with_params(temperature=temperature).fit(preds)
    pre = Precomputed(rule, preds)
    cands = rule.candidates(preds)
    best = None
    for c in cands:
        r = rule.with_params(**c)
        s = summary(pre.outcomes(r))
        score = cfg.score(s)
        if best is None or score > best[0] + 1e-12:
            best = (score, r, s)
    _, tuned, s = best
    info = {**asdict(cfg), "temperature": temperature, "n_sequences": len(preds), "n_candidates": len(cands),
            "on_tuning_data": s}
    return tuned, info
