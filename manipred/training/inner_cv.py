"""The inner folds the decision rule is tuned on, inside the training fold only: a fresh copy of the untrained
model per inner fold, trained on the others, predicts the held-out one (the test fold is never touched).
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
