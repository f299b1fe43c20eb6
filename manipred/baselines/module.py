"""``BaselineModule``: runs a non-gradient baseline (svm, hmm) inside the same Lightning loop as the networks.

Training batches are collected during the epoch and the baseline is fitted once at the epoch's end (no
optimiser); test/predict produce the same ``SequencePrediction`` outputs as ``ManipulationModule``.
"""
from __future__ import annotations

import lightning as L
import numpy as np
import torch

from manipred import registry
from manipred.models.module import PredictsSequences, check_checkpoint_dims
from manipred.models.outputs import batch_predictions


def to_checkpoint(obj):
    """Plain data with numpy inside -> tensors/lists, so checkpoints load with ``weights_only=True``."""
    if isinstance(obj, dict):
        return {k: to_checkpoint(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_checkpoint(v) for v in obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf":
            return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(obj)), "dtype": obj.dtype.str}
        return {"__ndarray_list__": obj.tolist(), "dtype": obj.dtype.str}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def from_checkpoint(obj):
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            return obj["__ndarray__"].numpy().astype(np.dtype(obj["dtype"]))
        if "__ndarray_list__" in obj:
            return np.array(obj["__ndarray_list__"], dtype=np.dtype(obj["dtype"]))
        return {k: from_checkpoint(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(from_checkpoint(v) for v in obj)
    return obj


def _unpad(batch: dict):
    feats = batch["features"].numpy()
    allowed = batch["class_mask"].numpy()
    for b, n in enumerate(batch["lengths"].tolist()):
        yield feats[b, :n], int(batch["target"][b]), allowed[b]


class BaselineModule(PredictsSequences, L.LightningModule):
    """A registered baseline (``{name: svm, ...}`` or ``{name: hmm, ...}``) fitted on the training fold only."""

    def __init__(self, baseline: str | dict = "svm") -> None:
        super().__init__()
        registry.split_spec("baseline", baseline)
        self.save_hyperparameters()
        self.baseline_spec = baseline
        self.automatic_optimization = False
        self.model = None
        self.dims = None
        self.fitted = False
        self._train: list = []
        self.test_predictions = []
        self._anchor = torch.nn.Parameter(torch.zeros(1), requires_grad=False)  # gives Lightning a device

    def setup(self, stage: str) -> None:
        if self.dims is None:
            self.dims = self._dims_from_trainer()
        if self.model is None:
            self.model = registry.build("baseline", self.baseline_spec)

    def on_train_epoch_start(self) -> None:
        self._train = []

    def training_step(self, batch: dict, batch_idx: int) -> None:
        if not self.fitted:
            self._train.extend(_unpad(batch))

    def on_train_epoch_end(self) -> None:
        if self.fitted:
            return
        seqs, targets, allowed = zip(*self._train)
        self.model.fit(list(seqs), list(targets), self.dims.n_classes, list(allowed))
        self.fitted = True
        self._train = []

    def configure_optimizers(self):
        return None  # non-gradient: fitted in on_train_epoch_end

    def predict_batch(self, batch: dict):
        probs = [self.model.predict_frames(x, allowed) for x, _, allowed in _unpad(batch)]
        T = batch["features"].shape[1]
        padded = np.zeros((len(probs), T, self.dims.n_classes))
        for b, p in enumerate(probs):
            padded[b, : p.shape[0]] = p
        return batch_predictions(batch, padded, None, self.dims.class_names)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["manipred_dims"] = vars(self.dims)
        checkpoint["manipred_baseline"] = {"fitted": self.fitted, "state": to_checkpoint(self.model.state_dict()) if self.fitted else None}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        from manipred.data.datamodule import Dims

        self.dims = Dims(**checkpoint["manipred_dims"])
        check_checkpoint_dims(self, self.dims)
        self.model = registry.build("baseline", self.baseline_spec)
        saved = checkpoint.get("manipred_baseline") or {}
        if saved.get("fitted"):
            self.model.load_state_dict(from_checkpoint(saved["state"]))
            self.fitted = True
