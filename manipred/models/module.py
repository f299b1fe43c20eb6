"""``ManipulationModule``: the Lightning wrapper (losses, optimiser, metrics, checkpoints) around ``ManipulationNet``,
built in ``setup`` from the data's dims, which the checkpoint keeps (with a V+F force network's architecture and
weights), so ``load_from_checkpoint`` needs no data and no force checkpoint."""
from __future__ import annotations

import sys
from pathlib import Path

import torch
from lightning.pytorch.cli import OptimizerCallable
from torchmetrics.classification import MulticlassAccuracy

from manipred.core import registry
from manipred.core.contract import Dims
from manipred.core.registry import EncoderSpec, HeadSpec
from manipred.core.errors import ConfigError
from manipred.models.curve import still_rising
from manipred.models.network import ManipulationNet
from manipred.models.task import SequenceTask, batch_predictions, check_classes

IGNORE = -100  # the target of padded frames: MulticlassAccuracy leaves them out
# (input_dim, n_classes, n_forces) of the dry builds at parse time: two, so an error of a stand-in size itself
# (a plugin needing input_dim divisible by its heads) is not taken for the spec's own
DRY_DIMS = ((240, 6, 4), (64, 3, 2))


class ManipulationModule(SequenceTask):
    """Projection -> causal encoder -> per-frame heads, trained with the weighted sum of head losses.

    Args:
        encoder: registered encoder name or spec, e.g. ``{name: lstm, hidden: 64, proj: 64}``.
        heads: head name -> spec; ``action`` (softmax, NLL every frame) and/or ``force`` (MSE), each with a
            ``weight`` (multi-task loss weights).
        optimizer: the optimiser (default Adam, adaptive learning rates as in the paper).
        force_stage: V+F (the paper's two-stage model): ``{config: FORCE_CFG, ckpt: CKPT}``, a force model (same
            tracker/backbone) whose clamped per-frame forces are appended to the features, frozen inside this
            one. Without ``ckpt``, ``manipred fit``/``crossval`` first train it from ``FORCE_CFG`` into
            ``ckpt``'s folder, so one config trains both.
        normalize: standardise each feature channel with the training split's mean and std (fitted at the
            start of every fit); ``false`` feeds the raw features.
    """

    def __init__(self, encoder: EncoderSpec = "lstm", heads: dict[str, HeadSpec] | None = None,
                 optimizer: OptimizerCallable = torch.optim.Adam, force_stage: dict | None = None,
                 normalize: bool = True) -> None:
        super().__init__()
        heads = heads if heads is not None else {"action": "action"}
        if not heads:
            raise ConfigError("model.heads is empty: give at least one head (action and/or force)")
        registry.split_spec("encoder", encoder)
        for spec in heads.values():
            registry.split_spec("head", spec)
        check_force_stage_spec(force_stage)
        self.save_hyperparameters(ignore=["optimizer"])
        self.encoder_spec, self.heads_spec, self.optimizer_fn = encoder, heads, optimizer
        self.force_stage_spec = force_stage
        if not isinstance(normalize, bool):
            raise ConfigError(f"model.init_args.normalize must be true or false, got {normalize!r}")
        self.normalize = normalize
        self._curve: list[dict] = []  # per-epoch training means of this fit (for the still-rising warning)
        self.force_stage_arch: dict | None = None  # the force network's encoder/heads/dims, once known
        self.net: ManipulationNet | None = None
        self._train_sums: dict = {}  # per-epoch sums of the training losses (see training_step)
        # the run's seed (set before the model is built): weights and each epoch's draws never depend on the global RNG
        self.init_seed = torch.initial_seed()

    @staticmethod
    def check_values(init_args: dict, where: str = "model.init_args") -> None:
        """Build the network and optimizer of ``init_args`` (parsed config) with stand-in sizes and throw them away:
        a rejected value (``hidden: 0``, ``lr: -1``) fails in one line before any data is read. An error that
        differs between the two sizes depends on the data: the real build decides. The global RNG is kept."""
        encoder = init_args.get("encoder") or "lstm"
        heads = init_args.get("heads") or {"action": "action"}
        with torch.random.fork_rng(devices=[]):
            seen = []
            for input_dim, n_classes, n_forces in DRY_DIMS:
                try:
                    net = ManipulationNet(input_dim, n_classes, n_forces, encoder, heads, where=where)
                except ConfigError as e:
                    seen.append(str(e))
                except Exception:  # noqa: BLE001 - not a rejected value: the real build reports it
                    return
                else:
                    seen.append(None)
            if seen[0] is not None and seen[0] == seen[1]:
                raise ConfigError(seen[0])
            if seen[0] is None:
                build_optimizer(init_args.get("optimizer"), net.parameters(), f"{where}.optimizer")

    def check_data(self, datamodule) -> None:
        """Data this model cannot learn from fails in one line before anything is built."""
        if "action" in self.heads_spec:
            check_classes(self, datamodule)

    def build(self, dims: Dims) -> None:
        self.dims = dims
        stage = None
        if self.force_stage_spec is not None:
            weights = None
            if self.force_stage_arch is None:  # first build: from the force model's checkpoint
                self.force_stage_arch, weights = read_force_stage(self.force_stage_spec["ckpt"], dims)
            with torch.random.fork_rng(devices=[]):  # its initial draw is overwritten by its weights
                stage = stage_net(self.force_stage_arch)
            if weights is not None:
                stage.load_state_dict(weights)
        with torch.random.fork_rng(devices=[]):  # a dedicated draw: same weights cold or warm feature cache
            torch.manual_seed(self.init_seed)
            self.net = ManipulationNet(dims.input_dim, dims.n_classes, dims.n_forces, self.encoder_spec,
                                       self.heads_spec, force_stage=stage, normalize=self.normalize)
        if "action" in self.net.heads:  # a force-only model has no classes to count (and may have one)
            check_classes(self)
            # frame accuracy pooled over the epoch's valid frames, synchronised under DDP
            self.val_acc = MulticlassAccuracy(num_classes=dims.n_classes, average="micro", ignore_index=IGNORE)

    def setup(self, stage: str) -> None:
        spec = self.force_stage_spec
        if self.net is not None:
            return
        if stage != "fit" and spec is not None and self.force_stage_arch is None and not Path(spec["ckpt"]).is_file():
            return  # test/predict --ckpt_path: on_load_checkpoint builds the net from the checkpoint
        self.build(self._dims_from_trainer())

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        super().on_save_checkpoint(checkpoint)
        if self.force_stage_arch is not None:
            checkpoint["manipred_force_stage"] = self.force_stage_arch

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        d = self.dims_from_checkpoint(checkpoint)
        if self.force_stage_spec is not None:
            if not isinstance(checkpoint.get("manipred_force_stage"), dict):
                raise ConfigError("checkpoint has model.force_stage but no manipred_force_stage (the force "
                                  "network's architecture): not a manipred V+F checkpoint")
            if self.net is None:  # the weights come with this checkpoint's state dict
                self.force_stage_arch = checkpoint["manipred_force_stage"]
        if self.net is None or (self.dims.input_dim, self.dims.class_names) != (d.input_dim, d.class_names):
            self.build(d)

    def on_fit_start(self) -> None:
        """``net.fit_data`` on this fit's training items; a resumed fit keeps the checkpoint's values."""
        self._curve = []
        items = getattr(getattr(self.trainer, "datamodule", None), "train_items", None)
        if self.net is not None and items and not self.trainer.ckpt_path:
            self.net.fit_data([it["features"] for it in items])

    def on_train_end(self) -> None:
        msg = still_rising(self._curve)
        if msg and self.trainer.is_global_zero:
            print(f"warning: {msg}", file=sys.stderr)

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        if self.net is None:
            raise ConfigError(f"model.init_args.force_stage.ckpt {self.force_stage_spec['ckpt']} does not exist and "
                              f"no checkpoint (--ckpt_path) holds the force stage")
        return self.net(batch["features"], batch["class_mask"], batch["lengths"])

    def loss(self, out: dict, batch: dict) -> tuple[torch.Tensor, dict]:
        """(weighted sum of the head losses, each head's loss), in a Lightning fit and in lockstep alike."""
        losses = {name: head.loss(out[name], batch) for name, head in self.net.heads.items()}
        return sum(self.net.heads[n].weight * l for n, l in losses.items()), losses

    def lockstep_reason(self) -> str | None:
        """Why this model cannot train in lockstep (``manipred.training.lockstep``); None: it can."""
        return self.net.encoder.lockstep_reason() if self.net is not None else "the network is not built"

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        out = self(batch)
        loss, losses = self.loss(out, batch)
        # epoch means, logged in on_train_epoch_end: a ``self.log`` per step costs a small model's CPU epoch much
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
        # dropout etc. draw from (seed, epoch) only: a resumed fit replays its epoch exactly, other work can't leak in
        torch.manual_seed((self.init_seed * 1_000_003 + self.current_epoch + 1) % (1 << 63))

    def on_train_epoch_end(self) -> None:
        sums, logs = self._train_sums, {}
        if sums.get("_n"):
            logs = {f"train/loss{'_' + n if n else ''}": v / sums["_n"]
                    for n, v in sums.items() if not n.startswith("_")}
        if sums.get("_frames"):
            logs["train/acc_frame"] = sums["_ok"].float() / sums["_frames"]
        self._curve.append({k: float(v) for k, v in logs.items()})
        for k, v in logs.items():  # per-process means (DDP: sync_dist averages them over ranks)
            self.log(k, v, prog_bar=k in ("train/loss", "train/acc_frame"), sync_dist=True)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        out = self(batch)
        bs = batch["features"].shape[0]
        for name, head in self.net.heads.items():
            self.log(f"val/loss_{name}", head.loss(out[name], batch), batch_size=bs, sync_dist=True)
        if "action" in out:
            m = batch["mask"]
            target = batch["target"][:, None].expand(m.shape).masked_fill(~m, IGNORE)
            self.val_acc.update(out["action"].argmax(-1), target)
            self.log("val/acc_frame", self.val_acc, on_step=False, on_epoch=True, prog_bar=True)

    def configure_optimizers(self):
        fn = self.optimizer_fn
        # the optimizer class: a partial's func, or (jsonargparse's partial) the class among its arguments
        cls = next((a for a in reversed(getattr(fn, "args", ())) if isinstance(a, type)), getattr(fn, "func", fn))
        shown = registry.non_default(cls, dict(getattr(fn, "keywords", None) or {}))
        return registry.construct("model.init_args.optimizer", lambda: fn(  # a force stage is frozen
            [p for p in self.parameters() if p.requires_grad]), shown or getattr(cls, "__name__", ""))

    def predict_batch(self, batch: dict):
        out = self(batch)
        probs = torch.softmax(out["action"].float(), -1) if "action" in out else None
        return batch_predictions(batch, probs, out.get("force"), self.dims.class_names)


def check_force_stage_spec(spec) -> None:
    if spec is not None and not (isinstance(spec, dict) and {"ckpt"} <= set(spec) <= {"config", "ckpt"}):
        got = sorted(spec) if isinstance(spec, dict) else type(spec).__name__
        raise ConfigError(f"model.init_args.force_stage needs keys ckpt (and config to train it), got {got}")


def read_force_stage(ckpt: str | Path, dims: Dims) -> tuple[dict, dict]:
    """(architecture, weights) of the force network in a ``manipred fit`` checkpoint, checked against the data."""
    from manipred.core.io import read_checkpoint

    path = Path(ckpt)
    if not path.is_file():
        raise ConfigError(f"model.init_args.force_stage.ckpt {path} does not exist (manipred fit/crossval train it "
                          f"from force_stage.config first)")
    raw = read_checkpoint(path)
    hp = raw.get("hyper_parameters") or {}
    if "encoder" not in hp or "heads" not in hp:
        raise ConfigError(f"model.init_args.force_stage {path}: not a ManipulationModule checkpoint")
    if "force" not in hp["heads"]:
        raise ConfigError(f"model.init_args.force_stage {path}: the model has no force head")
    arch = {"encoder": hp["encoder"], "heads": hp["heads"], "dims": dict(raw["manipred_dims"]),
            "force_stage": raw.get("manipred_force_stage"), "normalize": bool(hp.get("normalize", True))}
    if arch["dims"]["input_dim"] != dims.input_dim:
        raise ConfigError(f"model.init_args.force_stage {path}: expects {arch['dims']['input_dim']}-d features, "
                          f"this dataset's backbone gives {dims.input_dim}-d (use the same tracker/backbone)")
    weights = {k[len("net."):]: v for k, v in raw["state_dict"].items() if k.startswith("net.")}
    return arch, weights


def stage_net(arch: dict) -> ManipulationNet:
    """The force network of ``arch`` (untrained; its weights come from a state dict)."""
    d = Dims(**arch["dims"])
    inner = stage_net(arch["force_stage"]) if arch.get("force_stage") else None
    # no "normalize" (older checkpoints): a normalisation absent from the weights loads as the identity
    return ManipulationNet(d.input_dim, d.n_classes, d.n_forces, arch["encoder"], arch["heads"], force_stage=inner,
                           where="model.init_args.force_stage", normalize=arch.get("normalize", True))


def build_optimizer(spec, params, where: str):
    """The optimizer of a parsed config value (``{class_path, init_args}``, a path or a class) on ``params``."""
    from manipred.core.registry import plain

    spec = plain(spec) if spec is not None else torch.optim.Adam
    kwargs: dict = {}
    if isinstance(spec, dict) and isinstance(spec.get("class_path"), str):
        kwargs = dict(spec.get("init_args") or {})
        spec = spec["class_path"]
    if isinstance(spec, str):
        spec = registry.import_path(spec)
    if not callable(spec):
        return None
    shown = registry.non_default(spec, kwargs) or getattr(spec, "__name__", "")
    return registry.construct(where, lambda: spec(list(params), **kwargs), shown)
