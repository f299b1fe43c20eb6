"""``SequenceTask``, the base of both Lightning modules (networks and baselines): every test/predict batch becomes
``SequencePrediction`` objects (gathered over DDP ranks); the dims and the tuned decision rule go into the
checkpoint, and a checkpoint used with data of another size or other classes fails in one line."""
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

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self.test_predictions.extend(self.predict_batch(batch))

    def predict_step(self, batch: dict, batch_idx: int):
        preds = self.predict_batch(batch)
        self.test_predictions.extend(preds)
        return preds

    def on_test_epoch_start(self) -> None:
        self.test_predictions = []

    def on_test_epoch_end(self) -> None:
        self.test_predictions = gather_predictions(self.test_predictions)

    on_predict_epoch_start, on_predict_epoch_end = on_test_epoch_start, on_test_epoch_end

    def _dims_from_trainer(self) -> Dims:
        dm = datamodule(self)
        if dm is None or getattr(dm, "dims", None) is None:
            raise ConfigError("the model needs a manipred DataModule (data: ...) to know its input size and classes")
        return dm.dims

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["manipred_dims"] = asdict(self.dims)
        if self.manipred_decision is not None:
            checkpoint["manipred_decision"] = self.manipred_decision

    def dims_from_checkpoint(self, checkpoint: dict) -> Dims:
        """The checkpoint's dims, checked against the data's; also restores the decision record."""
        if "manipred_dims" not in checkpoint:
            raise ConfigError("checkpoint has no manipred_dims: not a manipred model checkpoint")
        self.manipred_decision = checkpoint.get("manipred_decision")
        dims = Dims(**checkpoint["manipred_dims"])
        have = getattr(datamodule(self), "dims", None)
        if have is not None and (have.input_dim, have.class_names) != (dims.input_dim, dims.class_names):
            raise ConfigError(f"checkpoint expects {dims.input_dim}-d features and {dims.n_classes} classes "
                              f"({', '.join(dims.class_names[:2])}, ...), the data gives {have.input_dim}-d and "
                              f"{have.n_classes} classes: a checkpoint from another config?")
        return dims


def datamodule(module: L.LightningModule):
    """The trainer's data module (None without a trainer)."""
    return getattr(module.trainer, "datamodule", None) if module._trainer is not None else None


def check_classes(module: L.LightningModule, dm=None) -> None:
    """A classifier on data it cannot classify (an object with fewer than 2 actions) fails in one line, naming
    the dataset file, instead of deep inside the metrics. ``dm``: default the trainer's."""
    dm = datamodule(module) if dm is None else dm
    if hasattr(dm, "check_classifiable"):
        dm.check_classifiable()


def distributed():
    """``torch.distributed`` when more than one process runs, else None."""
    import torch.distributed as dist

    return dist if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1 else None


def gather_predictions(preds: list) -> list:
    """Under DDP each rank tests a share: collect all on every rank, each seq_id once (the sampler repeats a few
    to even out the shares; a repeated sequence predicted differently means the ranks held different models)."""
    dist = distributed()
    if dist is None:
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


def batch_predictions(batch: dict, probs, forces, class_names: list[str]) -> list[SequencePrediction]:
    """probs: B×T×C, or a list of each sequence's T_b×C, or None when the model has no action head (then uniform);
    forces: B×T×M or None."""
    out = []
    lengths = batch["lengths"].tolist()
    for b, meta in enumerate(batch["meta"]):
        n = lengths[b]
        p = _np(probs[b][:n]) if probs is not None else np.full((n, len(class_names)), 1.0 / len(class_names))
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
