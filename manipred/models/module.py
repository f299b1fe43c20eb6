"""``ManipulationModule``: the Lightning wrapper (losses, optimiser, metrics, checkpoints) around ``ManipulationNet``.

The network is built in ``setup`` from the DataModule's ``dims`` (feature size, classes, fingers); the dims
are stored in the checkpoint so ``load_from_checkpoint`` rebuilds it without data.
"""
from __future__ import annotations

from typing import Any

import lightning as L
import torch
from lightning.pytorch.cli import OptimizerCallable

from manipred import registry
from manipred.errors import ConfigError
from manipred.models.network import ManipulationNet
from manipred.models.outputs import batch_predictions


class PredictsSequences:
    """Mixin: collect ``SequencePrediction`` objects during test/predict (the one output contract)."""

    manipred_decision: dict | None = None  # the tuned decision rule record (set by fit, kept in the checkpoint)

    def predict_batch(self, batch: dict) -> list:
        raise NotImplementedError

    def save_decision(self, checkpoint: dict) -> None:
        if self.manipred_decision is not None:
            checkpoint["manipred_decision"] = self.manipred_decision

    def load_decision(self, checkpoint: dict) -> None:
        self.manipred_decision = checkpoint.get("manipred_decision")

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

    def _dims_from_trainer(self):
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None or getattr(dm, "dims", None) is None:
            raise ConfigError("the model needs a manipred DataModule (data: ...) to know its input size and classes")
        return dm.dims


def gather_predictions(preds: list) -> list:
    """Under DDP every process tests a share of the sequences: collect all of them on every rank (the
    distributed sampler repeats a few sequences to even out uneven shares, so keep each seq_id once). A
    repeated sequence must have been predicted alike by both ranks, else the ranks held different models."""
    import numpy as np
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


def check_checkpoint_dims(module: L.LightningModule, ckpt_dims) -> None:
    """A checkpoint must match the data it is used with (feature size and classes)."""
    dm = getattr(module.trainer, "datamodule", None) if module._trainer is not None else None
    have = getattr(dm, "dims", None)
    if have is not None and (have.input_dim, have.class_names) != (ckpt_dims.input_dim, ckpt_dims.class_names):
        raise ConfigError(f"checkpoint expects {ckpt_dims.input_dim}-d features and {ckpt_dims.n_classes} classes "
                          f"({', '.join(ckpt_dims.class_names[:2])}, ...), the data gives {have.input_dim}-d and "
                          f"{have.n_classes} classes: a checkpoint from another config?")


class ManipulationModule(PredictsSequences, L.LightningModule):
    """Projection -> causal encoder -> per-frame heads, trained with the weighted sum of head losses.

    Args:
        encoder: registered encoder name or spec, e.g. ``{name: lstm, hidden: 64, proj: 64}``.
        heads: head name -> spec; ``action`` (softmax, NLL every frame) and/or ``force`` (MSE), each with a
            ``weight`` (multi-task loss weights).
        optimizer: the optimiser (default Adam, an adaptive-learning-rate method as the paper).
    """

    def __init__(self, encoder: str | dict = "lstm", heads: dict[str, Any] | None = None,
                 optimizer: OptimizerCallable = torch.optim.Adam) -> None:
        super().__init__()
        heads = heads if heads is not None else {"action": "action"}
        if not heads:
            raise ConfigError("model.heads is empty: give at least one head (action and/or force)")
        registry.split_spec("encoder", encoder)
        for spec in heads.values():
            registry.split_spec("head", spec)
        self.save_hyperparameters(ignore=["optimizer"])
        self.encoder_spec, self.heads_spec, self.optimizer_fn = encoder, heads, optimizer
        self.net: ManipulationNet | None = None
        self.dims = None
        self.test_predictions = []
        self._train_sums: dict = {}  # per-epoch sums of the training losses (see training_step)
        # The run's seed (LightningCLI seeds before it builds the model): initialisation and each epoch's
        # randomness are drawn from it alone, never from what data preparation left in the global RNG.
        self.init_seed = torch.initial_seed()

    # -- building ---------------------------------------------------------------------------------
    def build(self, dims) -> None:
        self.dims = dims
        with torch.random.fork_rng(devices=[]):  # a dedicated draw: same weights cold or warm feature cache
            torch.manual_seed(self.init_seed)
            self.net = ManipulationNet(dims.input_dim, dims.n_classes, dims.n_forces, self.encoder_spec,
                                       self.heads_spec)

    def setup(self, stage: str) -> None:
        if self.net is None:
            self.build(self._dims_from_trainer())

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["manipred_dims"] = vars(self.dims)
        self.save_decision(checkpoint)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        from manipred.data.datamodule import Dims

        if "manipred_dims" not in checkpoint:
            raise ConfigError("checkpoint has no manipred_dims: not a manipred model checkpoint")
        self.load_decision(checkpoint)
        d = Dims(**checkpoint["manipred_dims"])
        check_checkpoint_dims(self, d)
        if self.net is None or (self.dims.input_dim, self.dims.class_names) != (d.input_dim, d.class_names):
            self.build(d)

    # -- training ---------------------------------------------------------------------------------
    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        return self.net(batch["features"], batch["class_mask"], batch["lengths"])

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        out = self(batch)
        losses = {name: head.loss(out[name], batch) for name, head in self.net.heads.items()}
        loss = sum(self.net.heads[n].weight * l for n, l in losses.items())
        # Epoch means, logged once in on_train_epoch_end: a ``self.log`` per step costs ~1 ms each in
        # Lightning's bookkeeping, ~12% of an epoch of the paper's LSTM on CPU (benchmarks/RESULTS.md).
        bs = batch["features"].shape[0]
        sums = self._train_sums
        for n, l in (*losses.items(), ("", loss)):
            sums[n] = sums.get(n, 0.0) + l.detach() * bs
        sums["_n"] = sums.get("_n", 0) + bs
        if "action" in out:
            m = batch["mask"]
            ok = out["action"].detach().argmax(-1)[m] == batch["target"][:, None].expand(m.shape)[m]
            sums["_ok"], sums["_frames"] = sums.get("_ok", 0) + ok.sum(), sums.get("_frames", 0) + ok.numel()
        return loss

    def on_train_epoch_start(self) -> None:
        self._train_sums = {}
        # Dropout etc. draw from a state that depends on (seed, epoch) only, so a resumed fit replays the
        # epoch it restarts exactly and earlier work in the process (other folds, extraction) cannot leak in.
        torch.manual_seed((self.init_seed * 1_000_003 + self.current_epoch + 1) % (1 << 63))

    def on_train_epoch_end(self) -> None:
        sums, logs = self._train_sums, {}
        if sums.get("_n"):
            logs = {f"train/loss{'_' + n if n else ''}": v / sums["_n"] for n, v in sums.items() if not n.startswith("_")}
        if sums.get("_frames"):
            logs["train/acc_frame"] = sums["_ok"].float() / sums["_frames"]
        for k, v in logs.items():  # per-process means (DDP: sync_dist averages them over ranks)
            self.log(k, v, prog_bar=k in ("train/loss", "train/acc_frame"), sync_dist=True)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        out = self(batch)
        bs = batch["features"].shape[0]
        for name, head in self.net.heads.items():
            self.log(f"val/loss_{name}", head.loss(out[name], batch), batch_size=bs, sync_dist=True)
        if "action" in out:
            m = batch["mask"]
            ok = (out["action"].argmax(-1) == batch["target"][:, None])[m].float().mean()
            self.log("val/acc_frame", ok, batch_size=bs, prog_bar=True, sync_dist=True)

    def configure_optimizers(self):
        return self.optimizer_fn(self.parameters())

    # -- inference (the per-frame output contract) --------------------------------------------------
    def predict_batch(self, batch: dict):
        out = self(batch)
        probs = torch.softmax(out["action"].float(), -1) if "action" in out else None
        return batch_predictions(batch, probs, out.get("force"), self.dims.class_names)

