"""``stable``: the fixed stability rule, kept for comparison (label unchanged for k frames, top probability >= τ)."""
from __future__ import annotations

import numpy as np

from manipred.decision.base import DecisionRule
from manipred.core.registry import register


@register("decision", "stable")
class StableRule(DecisionRule):
    """Fixed stability rule: the same argmax label for k valid frames, each with top probability >= threshold (τ)."""

    name = "stable"
    max_threshold = 1.0

    def __init__(self, k: int = 5, threshold: float = 0.5, temperature: float = 1.0, min_frames: int = 0) -> None:
        super().__init__(k, threshold, temperature, min_frames)

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        return probs.max(1)
