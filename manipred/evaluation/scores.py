"""Building blocks of the metrics on one sequence's per-frame probabilities: the stable decision frame, the
whole-video scores, entropy, and the touch-aligned time axis."""
from __future__ import annotations

import numpy as np

from manipred.core.errors import ConfigError, DataError
from manipred.decision.stable import StableRule
from manipred.decision.threshold import entropy  # noqa: F401 - the evaluation's entropy is the rules' one


def decision_frame(probs: np.ndarray, k: int, tau: float, mask: np.ndarray | None = None) -> int | None:
    """The ``stable`` decision rule's frame (``manipred.decision.stable``, shared with the streaming predictor):
    the first at which the argmax label has been the same with top probability >= ``tau`` for ``k`` valid frames."""
    if k < 1:
        raise ConfigError(f"decision_frame: k must be >= 1, got {k}")
    return StableRule(k, tau).decide(probs, mask).frame


def video_scores(probs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Whole-video class scores: the valid frames' scores averaged with weight ``t + 1`` at frame ``t`` (the
    later, the more of the video seen), so the result is a distribution when the rows are."""
    probs = np.asarray(probs, dtype=np.float64)
    T = probs.shape[0]
    valid = np.ones(T, bool) if mask is None else np.asarray(mask, bool)
    w = np.arange(1, T + 1, dtype=np.float64) * valid
    if w.sum() <= 0:
        raise DataError("video_scores: no valid frame")
    return (w[:, None] * probs).sum(0) / w.sum()


def aligned_indices(n_frames: int, touch: int, n_before: int, n_after: int) -> np.ndarray:
    """Frame index at each point of the touch-aligned time axis (nearest frame; -1: none, when ``touch == 0``):
    point ``n_before`` is exactly the touch frame and the last point the last frame."""
    before = np.floor(np.arange(n_before) * touch / n_before).astype(int) if touch > 0 else np.full(n_before, -1)
    after = touch + np.floor(np.arange(n_after) * (n_frames - 1 - touch) / (n_after - 1) + 0.5).astype(int)
    return np.concatenate([before, after])


def aligned_axis(n_before: int, n_after: int) -> np.ndarray:
    """x of the aligned axis: ``-1 + i/n_before`` before contact (in ``[-1, 0)``), ``j/(n_after-1)`` after
    (``[0, 1]``); the touching point is x = 0 at index ``n_before``."""
    return np.concatenate([-1.0 + np.arange(n_before) / n_before, np.arange(n_after) / (n_after - 1)])
