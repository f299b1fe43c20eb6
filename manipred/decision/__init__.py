"""Decision rules: when to commit to a label, from one sequence's causal per-frame probabilities (kind
``decision``: ``stable``, ``threshold``, ``teaser``; the contract in ``manipred.decision.base``)."""
from __future__ import annotations

from typing import Any

from manipred.core import registry
from manipred.core.errors import ConfigError
from manipred.decision.base import Decision, DecisionRule, DecisionStream, scale_temperature

DEFAULT = {"name": "threshold"}  # new runs: tuned on the training fold by `manipred fit`
UNTUNED_FALLBACK = {"name": "stable", "k": 5, "threshold": 0.5}  # checkpoints from before decision rules


def build(spec: Any = None, where: str = "decision") -> DecisionRule:
    """A rule from a registered spec (None: ``DEFAULT``)."""
    rule = registry.build("decision", DEFAULT if spec is None else spec, where=where)
    if not isinstance(rule, DecisionRule):
        raise ConfigError(f"decision {spec!r} does not build a manipred.decision.DecisionRule")
    return rule


__all__ = ["Decision", "DecisionRule", "DecisionStream", "build", "scale_temperature", "DEFAULT",
           "UNTUNED_FALLBACK"]
