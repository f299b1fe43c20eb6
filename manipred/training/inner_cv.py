"""The inner folds the decision rule is tuned on, inside the training fold only.

The training fold is split into ``tuning.k_inner`` inner folds (grouped by subject when there are enough
subjects, else stratified by class, else plain k-fold; shuffled with the run's seed). For each inner fold a
fresh copy of the *untrained* model (the same class and arguments, so any model or baseline works through the
same contract) is trained on the other inner folds, as one more model of the run's plan
(``manipred.training.pipeline``), and predicts the held-out one. The out-of-fold predictions of the whole training fold
are what ``manipred.decision.tuning.tune`` sees; the test fold is never touched. A rule with nothing to tune
(``stable``, or every parameter given) and no calibration trains nothing.

Cost: k_inner extra fits on (k_inner − 1)/k_inner of the training data each (about twice the fit for
k_inner = 3); ``tuning.max_epochs`` shortens the inner fits.
"""
from __future__ import annotations


import lightning as L
import numpy as np

from manipred.core.errors import DataError


def inner_folds(items: list[dict], k: int, seed: int) -> list[tuple[list[int], list[int]]]:
    """(train indices, held-out indices) of each inner fold over the training items."""
    from sklearn.model_selection import GroupKFold, KFold, StratifiedKFold

    n = len(items)
    if n < k:
        raise DataError(f"tuning.k_inner={k}: the training fold has only {n} sequences (need >= k_inner)")
    idx = np.arange(n)
    subjects = [str(it["meta"].get("subject")) for it in items]
    labels = [int(it["target"]) for it in items]
    if len(set(subjects)) >= k:
        splits = GroupKFold(n_splits=k).split(idx, labels, subjects)
    elif min(np.bincount(np.unique(labels, return_inverse=True)[1])) >= k:
        splits = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed).split(idx, labels)
    else:
        splits = KFold(n_splits=k, shuffle=True, random_state=seed).split(idx)
    return [(tr.tolist(), te.tolist()) for tr, te in splits]


class InnerData(L.LightningDataModule):
    """One inner fold of an outer ``SequenceDataModule`` (same items, batching and dims)."""

    def __init__(self, parent, train_items: list[dict], test_items: list[dict]) -> None:
        super().__init__()
        self.parent, self.dims = parent, parent.dims
        self.train_items, self.test_items = train_items, test_items

    def train_dataloader(self):
        return self.parent._loader(self.train_items, shuffle=True)

    def test_dataloader(self):
        return self.parent._loader(self.test_items, shuffle=False)
