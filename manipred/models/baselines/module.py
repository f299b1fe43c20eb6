"""``BaselineModule``: a non-gradient baseline (svm, hmm) in the Lightning loop of the networks, fitted at the end
of the first epoch on each training sequence once, in ``seq_id`` order, whatever the shuffling: under DDP rank 0
fits on the gathered shares and broadcasts the state (or its one-line error), so all ranks test one model.
"""
from __future__ import annotations

import numpy as np
import torch

from manipred.core import registry
from manipred.core.registry import BaselineSpec
from manipred.models.baselines.base import DegenerateFitError
from manipred.core.errors import DataError, ManipredError
from manipred.models.task import SequenceTask, batch_predictions, check_classes, distributed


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
    feats = batch["features"].cpu().numpy()
    allowed = batch["class_mask"].cpu().numpy()
    for b, n in enumerate(batch["lengths"].tolist()):
        yield feats[b, :n], int(batch["target"][b]), allowed[b]


def gather_training_set(share: list[tuple]) -> list[tuple] | None:
    """(seq_id, features, target, allowed) of every rank's share, each seq_id once, in seq_id order, on rank 0
    (None on the other ranks). Without DDP: the share itself, deduplicated and sorted the same way."""
    dist = distributed()
    if dist is not None:
        shares = [None] * dist.get_world_size() if dist.get_rank() == 0 else None
        dist.gather_object(share, shares, dst=0)
        if dist.get_rank() != 0:
            return None
        share = [item for s in shares for item in s]
    return sorted({item[0]: item for item in reversed(share)}.values(), key=lambda item: item[0])


class BaselineModule(SequenceTask):
    """A registered baseline (``{name: svm, ...}`` or ``{name: hmm, ...}``) fitted on the training fold only."""

    def __init__(self, baseline: BaselineSpec = "svm") -> None:
        super().__init__()
        registry.split_spec("baseline", baseline)
        self.save_hyperparameters()
        self.baseline_spec = baseline
        self.automatic_optimization = False
        self.model = None
        self.fitted = False
        self._train: list = []
        self._anchor = torch.nn.Parameter(torch.zeros(1), requires_grad=False)  # gives Lightning a device

    @staticmethod
    def check_values(init_args: dict, where: str = "model.init_args") -> None:
        """Build the baseline of ``init_args`` once: a rejected value fails in one line at parse time."""
        registry.build("baseline", init_args.get("baseline") or "svm", where=f"{where}.baseline")

    def check_data(self, datamodule) -> None:
        check_classes(self, datamodule)

    def setup(self, stage: str) -> None:
        check_classes(self)
        if self.dims is None:
            self.dims = self._dims_from_trainer()
        if self.model is None:
            self.model = registry.build("baseline", self.baseline_spec, where="model.init_args.baseline")

    def on_train_epoch_start(self) -> None:
        self._train = []

    def training_step(self, batch: dict, batch_idx: int) -> None:
        if not self.fitted:
            ids = [m["seq_id"] for m in batch["meta"]]
            self._train.extend((sid, *item) for sid, item in zip(ids, _unpad(batch)))

    def on_train_epoch_end(self) -> None:
        if self.fitted:
            return
        train, self._train = gather_training_set(self._train), []
        dist, failure, outcome = distributed(), None, None
        if train is not None:  # rank 0, or the only process, fits
            try:
                self._fit(train)
                outcome = ("state", self.model.state_dict()) if dist is not None else None
            except Exception as e:  # noqa: BLE001 - re-raised below, after the other ranks have been told
                failure = e
                outcome = ("error", isinstance(e, ManipredError), str(e) or type(e).__name__)
        if dist is not None:
            box = [outcome]
            dist.broadcast_object_list(box, src=0)
            outcome = box[0]
        if failure is not None:
            raise failure
        if outcome is not None and outcome[0] == "error":
            raise ManipredError(outcome[2]) if outcome[1] else RuntimeError(f"the fit on rank 0 failed: {outcome[2]}")
        if outcome is not None and train is None:
            self.model.load_state_dict(outcome[1])
        self.fitted = True

    def _fit(self, train: list[tuple]) -> None:
        ids, seqs, targets, allowed = zip(*train)
        for sid, x in zip(ids, seqs):
            if not np.isfinite(x).all():
                raise DataError(f"sequence {sid}: its features hold NaN or inf (frame "
                                f"{int(np.flatnonzero(~np.isfinite(x).all(1))[0])}); the baseline cannot be fitted")
        try:
            self.model.fit(list(seqs), list(targets), self.dims.n_classes, list(allowed))
        except DegenerateFitError as e:
            raise e.named(list(self.dims.class_names)) from None

    def configure_optimizers(self):
        return None  # non-gradient: fitted in on_train_epoch_end

    def predict_batch(self, batch: dict):
        probs = [self.model.predict_frames(x, allowed) for x, _, allowed in _unpad(batch)]
        return batch_predictions(batch, probs, None, self.dims.class_names)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        super().on_save_checkpoint(checkpoint)
        state = to_checkpoint(self.model.state_dict()) if self.fitted else None
        checkpoint["manipred_baseline"] = {"fitted": self.fitted, "state": state}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.dims = self.dims_from_checkpoint(checkpoint)
        self.model = registry.build("baseline", self.baseline_spec, where="model.init_args.baseline")
        saved = checkpoint.get("manipred_baseline") or {}
        if saved.get("fitted"):
            self.model.load_state_dict(from_checkpoint(saved["state"]))
            self.fitted = True
