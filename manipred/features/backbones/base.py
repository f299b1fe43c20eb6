"""The backbone interface every registered backbone implements."""
from __future__ import annotations

from typing import Any

import numpy as np


class Backbone:
    """Maps hand patches to feature vectors.

    ``__call__(patches)``: ``patches`` is N×S×S×3 uint8 RGB with S = ``input_size``; returns N×D float32,
    D = ``feature_dim``. ``forwards`` counts patches processed (a warm cache must leave it at 0).
    ``cache_key()`` returns everything that changes the outputs (name, weights identity, precision, ...).
    """

    name: str = "backbone"
    input_size: int = 224
    feature_dim: int = 0

    def __init__(self) -> None:
        self.forwards = 0

    def __call__(self, patches: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, "input_size": self.input_size, "feature_dim": self.feature_dim}
