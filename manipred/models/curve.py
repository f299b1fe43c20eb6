"""Is a training curve still rising at its last epoch? (A fit stopped too early is the usual small-data fault.)"""
from __future__ import annotations

import numpy as np

MIN_EPOCHS = 6  # fewer epochs: too short a curve to judge


def theil_sen(y: np.ndarray) -> float:
    """The median of the pairwise slopes: a trend that one noisy epoch cannot make."""
    i, j = np.triu_indices(len(y), 1)
    return float(np.median((y[j] - y[i]) / (j - i)))


def still_rising(history: list[dict], acc_gain: float = 0.01, loss_drop: float = 0.02) -> str | None:
    """One line when the last epochs of ``history`` (per epoch: ``train/acc_frame`` and/or ``train/loss``) still
    improve: the robust slope over the last quarter of the epochs (at least 5) gains ``acc_gain`` accuracy
    or lowers the loss by ``loss_drop`` of its level over that window; else None."""
    n = len(history)
    if n < MIN_EPOCHS:
        return None
    w = max(5, n // 4)

    def window(key: str) -> np.ndarray | None:
        y = np.array([h[key] for h in history[-w:] if key in h], dtype=np.float64)
        return y if len(y) == w and np.isfinite(y).all() else None

    acc, loss = window("train/acc_frame"), window("train/loss")
    if acc is not None:  # accuracy known: trust it over the loss (which keeps creeping down near 100 %)
        gain = theil_sen(acc) * (w - 1)
        if gain >= acc_gain:
            return (f"fit: the training curve is still rising at the last epoch (train/acc_frame {gain:+.3f} over "
                    f"the last {w} of {n} epochs): more epochs (trainer.max_epochs) would likely fit better")
        return None
    if loss is not None:
        change = theil_sen(loss) * (w - 1)
        if -change >= loss_drop * max(abs(float(np.median(loss))), 1e-12):
            return (f"fit: the training curve is still falling at the last epoch (train/loss {change:+.3g} over "
                    f"the last {w} of {n} epochs): more epochs (trainer.max_epochs) would likely fit better")
    return None
