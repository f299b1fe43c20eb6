"""The task base both Lightning modules derive from (as torchgeo's ``BaseTask``): ``ManipulationModule``
(networks) and ``BaselineModule`` (svm, hmm) are ``SequenceTask``s.

A task learns its ``Dims`` from the data module when the trainer sets it up (or from a checkpoint), turns
every test/predict batch into ``SequencePrediction`` objects (the one output contract), gathers them over
DDP ranks, and stores the dims and the tuned decision rule in its checkpoints; a checkpoint used with data of
another size or other classes fails in one line. Subclasses implement ``predict_batch``.
"""
from __future__ import annotations

from dataclasses import asdict

import lightning as L
import numpy as np
import torch

from manipred.core.contract import Dims, SequencePrediction
from manipred.core.errors import ConfigError


class SequenceTask(L.LightningModule):
    """Test/predict -> ``SequencePrediction`` per sequence; dims and decision rule kept in the checkpoint."""

    manipred_decision: dict | None = None  # the tuned decision rule record (set by fit, kept in the checkpoint)

    def __init__(self) -> None:
        super().__init__()
        self.dims: Dims | None = None
        self.test_predictions: list[SequencePrediction] = []

    def predict_batch(self, batch: dict) -> list[SequencePrediction]:
        raise NotImplementedError

    # -- test / predict: the per-frame output contract ------------------------------------------------
    def test_step(self, batch: dict, batch_idx: int) -> None:
        self.test_predictions.extend(self.predict_batch(batch))

    def predict_step(self, batch: dict, batch_idx: int):
        preds = self.predict_batch(batch)
        self.test_predictions.extend(preds)
        return preds

    def on_test_epoch_start(self) -> None:
        self.test_predictions = []

    def on_predict_epoch_start(self) -> None:
        self.test_predictions = []

    def on_test_epoch_end(self) -> None:
        self.test_predictions = gather_predictions(self.test_predictions)

    def on_predict_epoch_end(self) -> None:
        self.test_predictions = gather_predictions(self.test_predictions)

    # -- dims and checkpoints ----------------------------------------------------------------------------
    def _dims_from_trainer(self) -> Dims:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None or getattr(dm, "dims", None) is None:
            raise ConfigError("the model needs a manipred DataModule (data: ...) to know its input size and classes")
        return dm.dims

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["manipred_dims"] = asdict(self.dims)
        if self.manipred_decision is not None:
            checkpoint["manipred_decision"] = self.manipred_decision

    def dims_from_checkpoint(self, checkpoint: dict) -> Dims:
        """The checkpoint's dims (checked against the data module's, when there is one); also restores the
        decision record."""
        if "manipred_dims" not in checkpoint:
            raise ConfigError("checkpoint has no manipred_dims: not a manipred model checkpoint")
        self.manipred_decision = checkpoint.get("manipred_decision")
        dims = Dims(**checkpoint["manipred_dims"])
        check_checkpoint_dims(self, dims)
        return dims


def check_classes(module: L.LightningModule, dm=None) -> None:
    """A classifier (a model with an action head, a baseline) on data it cannot classify (an object with fewer
    than 2 actions) fails in one line, naming the dataset file, instead of deep inside the metrics. ``dm``: the
    data module (default: the trainer's)."""
    if dm is None:
        dm = getattr(module.trainer, "datamodule", None) if module._trainer is not None else None
    if hasattr(dm, "check_classifiable"):
        dm.check_classifiable()


def check_checkpoint_dims(module: L.LightningModule, ckpt_dims: Dims) -> None:
    """A checkpoint must match the data it is used with (feature size and classes)."""
    dm = getattr(module.trainer, "datamodule", None) if module._trainer is not None else None
    have = getattr(dm, "dims", None)
    if have is not None and (have.input_dim, have.class_names) != (ckpt_dims.input_dim, ckpt_dims.class_names):
        raise ConfigError(f"checkpoint expects {ckpt_dims.input_dim}-d features and {ckpt_dims.n_classes} classes "
                          f"({', '.join(ckpt_dims.class_names[:2])}, ...), the data gives {have.input_dim}-d and "
                          f"{have.n_classes} classes: a checkpoint from another config?")


def gather_predictions(preds: list) -> list:
    """Under DDP every process tests a share of the sequences: collect all of them on every rank (the
    distributed sampler repeats a few sequences to even out uneven shares, so keep each seq_id once). A
    repeated sequence must have been predicted alike by both ranks, else the ranks held different models."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return preds
    shares: list = [None] * dist.get_world_size()
    dist.all_gather_object(shares, preds)
    kept: dict = {}
    for p in sorted((p for share in shares for p in share), key=lambda p: p.seq_id):
        first = kept.setdefault(p.seq_id, p)
        if first is not p and not np.allclose(first.probs, p.probs, atol=1e-3):
            raise RuntimeError(f"sequence {p.seq_id}: two DDP ranks predicted it differently (max difference "
                               f"{np.abs(first.probs - p.probs).max():.3g}): the ranks test different models")
    return list(kept.values())


def batch_predictions(batch: dict, probs: torch.Tensor | np.ndarray | None, forces, class_names: list[str]
                      ) -> list[SequencePrediction]:
    """probs: B×T×C (or None when the model has no action head: then uniform); forces: B×T×M or None."""
    out = []
    lengths = batch["lengths"].tolist()
    for b, meta in enumerate(batch["meta"]):
        n = lengths[b]
        p = _np(probs[b, :n]) if probs is not None else np.full((n, len(class_names)), 1.0 / len(class_names))
        out.append(SequencePrediction(
            # no action head: no action prediction to score (target -1 leaves it out of the action metrics)
            seq_id=meta["seq_id"], probs=p, target=int(batch["target"][b]) if probs is not None else -1,
            class_names=class_names,
            touch_frame=int(meta["touch_frame"]),
            forces=_np(forces[b, :n]) if forces is not None else None,
            forces_true=_np(batch["forces"][b, :n]) if (forces is not None and bool(batch["has_forces"][b])) else None,
            meta=dict(meta)))
    return out


def _np(x) -> np.ndarray:
    return x.detach().float().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
