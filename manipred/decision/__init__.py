"""Decision rules: when to commit to a label, from one sequence's causal per-frame probabilities.

Registered as kind ``decision`` (``stable``, ``threshold``, ``teaser``); ``build(spec)`` makes one from a
name or ``{name: ..., **params}``. The contract is in ``manipred.decision.base``; tuning on training data in
``manipred.decision.tuning``; temperature scaling in ``manipred.decision.calibration``.
"""
from __future__ import annotations

from typing import Any

from manipred.decision.base import Decision, DecisionRule, DecisionStream, scale_temperature

DEFAULT = {"name": "threshold"}  # new runs: tuned on the training fold by `manipred fit`
UNTUNED_FALLBACK = {"name": "stable", "k": 5, "threshold": 0.5}  # checkpoints from before decision rules


def build(spec: Any = None, where: str = "decision") -> DecisionRule:
    """A rule from a registered spec (None: ``DEFAULT``)."""
    from manipred.core import registry
    from manipred.core.errors import ConfigError

    rule = registry.build("decision", DEFAULT if spec is None else spec, where=where)
    if not isinstance(rule, DecisionRule):
        raise ConfigError(f"decision {spec!r} does not build a manipred.decision.DecisionRule")
    return rule


__all__ = ["Decision", "DecisionRule", "DecisionStream", "build", "scale_temperature", "DEFAULT",
           "UNTUNED_FALLBACK"]
