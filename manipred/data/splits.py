"""Train/test splits over sequences: leave-one-subject-out (the paper), predefined (split column), k-fold
grouped by subject (stratified by class as far as the subjects allow), or k-fold over sequences."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

from manipred.data.manifest import SequenceRecord
from manipred.core.errors import ConfigError


@dataclass(frozen=True)
class Fold:
    name: str
    train: tuple[int, ...]
    test: tuple[int, ...]


Scheme = Literal["loso", "predefined", "kfold", "kfold_sequences"]  # the split schemes ``folds`` knows


def folds(records: list[SequenceRecord], scheme: Scheme = "loso", k: int = 5, seed: int = 0) -> list[Fold]:
    """Every fold of ``scheme``: 'loso' (one fold per subject, sorted), 'predefined' (rows whose split is
    'test' form the test set, 'train' the training set), 'kfold' (k folds of whole subjects: no subject is
    on both sides; stratified by class as far as the subjects allow, ``StratifiedGroupKFold``), or
    'kfold_sequences' (k folds of sequences stratified by class; a subject can be on both sides)."""
    idx = np.arange(len(records))
    if scheme == "loso":
        subjects = sorted({r.subject for r in records})
        if len(subjects) < 2:
            raise ConfigError(f"split 'loso' needs at least 2 subjects, the dataset has {len(subjects)}")
        return [Fold(f"subject={s}", tuple(int(i) for i in idx if records[i].subject != s),
                     tuple(int(i) for i in idx if records[i].subject == s)) for s in subjects]
    if scheme == "predefined":
        bad = sorted({r.split for r in records} - {"train", "test", "val", ""})
        if bad:
            raise ConfigError(f"split 'predefined': manifest split values {bad}, expected train/test/val")
        train = tuple(int(i) for i in idx if records[i].split == "train")
        test = tuple(int(i) for i in idx if records[i].split == "test")
        if not train or not test:
            raise ConfigError("split 'predefined' needs rows with split=train and split=test in the manifest")
        return [Fold("predefined", train, test)]
    if scheme in ("kfold", "kfold_sequences"):
        from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

        if k < 2:
            raise ConfigError(f"split {scheme!r}: data.k={k}, expected >= 2")
        labels = [r.label for r in records]
        if scheme == "kfold":
            subjects = [r.subject for r in records]
            if len(set(subjects)) < k:
                raise ConfigError(f"split 'kfold' groups by subject: data.k={k} folds need at least {k} subjects, "
                                  f"the dataset has {len(set(subjects))} (lower data.k, or split: kfold_sequences)")
            splitter, groups = StratifiedGroupKFold(n_splits=k, shuffle=True, random_state=seed), subjects
        else:
            if len(records) < k:
                raise ConfigError(f"split 'kfold_sequences': data.k={k} folds need at least {k} sequences, "
                                  f"the dataset has {len(records)}")
            splitter, groups = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed), None
        with warnings.catch_warnings():  # "the least populated class has fewer members than n_splits"
            warnings.simplefilter("ignore", UserWarning)
            try:
                parts = list(splitter.split(idx, labels, groups))
            except ValueError as e:  # every class has fewer sequences than k: nothing to stratify
                if groups is None:
                    raise ConfigError(f"split {scheme!r} with data.k={k}: {e}") from None
                from sklearn.model_selection import GroupKFold

                parts = list(GroupKFold(n_splits=k, shuffle=True, random_state=seed).split(idx, labels, groups))
        out = [Fold(f"kfold={i}", tuple(int(x) for x in tr), tuple(int(x) for x in te))
               for i, (tr, te) in enumerate(parts)]
        empty = [f.name for f in out if not f.test or not f.train]
        if empty:
            raise ConfigError(f"split {scheme!r} with data.k={k}: fold(s) {', '.join(empty)} came out empty")
        return out
    raise ConfigError(f"unknown split scheme {scheme!r} (expected loso, predefined, kfold or kfold_sequences)")


def select_fold(all_folds: list[Fold], fold: int | str) -> Fold:
    """A fold by index (negative counts from the end) or by name/subject (e.g. 's4' or 'subject=s4')."""
    if isinstance(fold, int):
        if not -len(all_folds) <= fold < len(all_folds):
            raise ConfigError(f"fold {fold} out of range: there are {len(all_folds)} folds")
        return all_folds[fold]
    for f in all_folds:
        if f.name == fold or f.name.split("=", 1)[-1] == str(fold):
            return f
    raise ConfigError(f"unknown fold {fold!r} (folds: {', '.join(f.name for f in all_folds)})")
