"""Tuning the decision rule after ``fit``, on the training fold only: inner cross-validation.

The training fold is split into ``tuning.k_inner`` inner folds (grouped by subject when there are enough
subjects, else stratified by class, else plain k-fold; shuffled with the run's seed). For each inner fold a
fresh copy of the *untrained* model (the same class and arguments, so any model or baseline works through the
same contract) is fitted with the same Lightning loop on the other inner folds and predicts the held-out one.
The out-of-fold predictions of the whole training fold are what ``manipred.decision.tuning.tune`` sees; the
test fold is never touched. A rule with nothing to tune (``stable``, or every parameter given) and no
calibration trains nothing.

Cost: k_inner extra fits on (k_inner − 1)/k_inner of the training data each (about twice the fit for
k_inner = 3); ``tuning.max_epochs`` shortens the inner fits.
"""
from __future__ import annotations

import copy
from typing import Any

import lightning as L
import numpy as np
import torch

from manipred.decision import UNTUNED_FALLBACK, DecisionRule, build
from manipred.decision.tuning import TuningConfig
from manipred.errors import DataError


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


def out_of_fold_predictions(template: L.LightningModule, datamodule, outer: L.Trainer, cfg: TuningConfig,
                            seed: int) -> list:
    """Predictions for every training sequence by an inner model that did not train on it. The inner models
    train in lockstep (``manipred.models.lockstep``: one process, stacked weights, the same math as separate
    fits) when the model supports it and ``--lockstep`` is not false, else one Lightning fit each."""
    items = datamodule.train_items
    splits = inner_folds(items, cfg.k_inner, seed)
    trained = _lockstep_models(template, datamodule, outer, cfg, splits)
    preds: list = []
    for i, (tr, te) in enumerate(splits):
        L.seed_everything(seed + 1 + i, verbose=False)
        data = InnerData(datamodule, [items[j] for j in tr], [items[j] for j in te])
        trainer = L.Trainer(max_epochs=cfg.max_epochs or outer.max_epochs, accelerator=type(outer.accelerator)(),
                            devices=1, precision=outer.precision, gradient_clip_val=outer.gradient_clip_val,
                            deterministic=torch.are_deterministic_algorithms_enabled(), logger=False,
                            enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                            num_sanity_val_steps=0, limit_val_batches=0)
        if trained is None:
            model = copy.deepcopy(template)
            trainer.fit(model, datamodule=data)
        else:
            model = trained[i]
        trainer.test(model, datamodule=data, verbose=False)
        preds += list(model.test_predictions)
    return preds


def _lockstep_models(template, datamodule, outer, cfg: TuningConfig, splits) -> list | None:
    """The k_inner inner models trained in lockstep (or loaded: ``template.manipred_lockstep["inner"]``, trained
    by crossval's lockstep run), or None: train them one by one (unsupported model, or ``--lockstep false``)."""
    from manipred.models import lockstep

    plan = getattr(template, "manipred_lockstep", None) or {}
    if plan.get("inner") is None and not lockstep.wanted(plan.get("mode")):
        return None
    if not hasattr(template, "build") or getattr(datamodule, "dims", None) is None:
        return None
    models = []
    for _ in splits:
        m = copy.deepcopy(template)
        m.manipred_lockstep = None
        m.build(datamodule.dims)
        models.append(m)
    items = datamodule.train_items
    if plan.get("inner") is not None:
        ids = [[items[j]["meta"]["seq_id"] for j in tr] for tr, _ in splits]
        if ids != plan["inner_ids"]:
            raise RuntimeError("lockstep weights: the inner folds differ from the ones they were trained on")
        for m, state in zip(models, plan["inner"]):
            m.net.load_state_dict(state)
        return models
    reason = lockstep.why_not(models[0], outer, datamodule)
    if reason:
        if plan.get("mode") is True:
            print(f"lockstep: not possible here ({reason}): the inner models train one by one")
        return None
    epochs = cfg.max_epochs or outer.max_epochs
    lockstep.train([lockstep.Job(m, [items[j] for j in tr], datamodule.seed, epochs, datamodule.batch_size)
                    for m, (tr, _) in zip(models, splits)])
    return models


def tune_decision(spec: Any, template: L.LightningModule, datamodule, outer: L.Trainer, cfg: TuningConfig,
                  seed: int) -> tuple[dict, list]:
    """(the decision record stored in the checkpoint: ``{"rule": {name, **params}, "tuning": {...} | None}``,
    the out-of-fold training predictions it was tuned on; empty when nothing was tuned)."""
    from manipred.decision import tuning

    rule: DecisionRule = build(spec)
    if not rule.needs_tuning and cfg.calibration == "none":
        return {"rule": rule.spec(), "tuning": None}, []
    if "action" not in (getattr(template, "heads_spec", None) or {"action": True}):
        # a force-only model makes no action decision: nothing to tune (streaming keeps the stable rule)
        return {"rule": build(UNTUNED_FALLBACK).spec(), "tuning": None}, []
    n = len(datamodule.train_items)
    if n < cfg.k_inner:  # too few training sequences for inner folds: say so, keep the fixed stable rule
        print(f"decision: the training fold has only {n} sequences (< tuning.k_inner={cfg.k_inner}): not tuned, "
              f"using the stable rule (k=5, threshold=0.5)")
        return {"rule": build(UNTUNED_FALLBACK).spec(),
                "tuning": {"skipped": f"{n} training sequences < k_inner {cfg.k_inner}"}}, []
    print(f"decision: tuning {rule.name} on out-of-fold predictions of {cfg.k_inner} inner models "
          f"({n} training sequences)")
    preds = out_of_fold_predictions(template, datamodule, outer, cfg, seed)
    tuned, info = tuning.tune(rule, preds, cfg)
    s = info["on_tuning_data"]
    print(f"decision: {tuned.name} k={tuned.k} threshold={tuned.threshold:.4g} min_frames={tuned.min_frames} "
          f"temperature={tuned.temperature:.4g} (training out-of-fold: acc {s['acc']:.3f}, earliness "
          f"{s['earliness']:.3f}, hm {s['hm']:.3f})")
    return {"rule": tuned.spec(), "tuning": info}, preds
