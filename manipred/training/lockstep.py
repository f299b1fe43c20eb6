"""Lockstep: the models of a plan trained in one process, one optimiser step of every model at a time.

Each model keeps its own items, batch order, network, heads, loss and optimiser, exactly as its Lightning fit
would; only the encoder's heavy part runs for all models at once (the encoder's ``stacked_forward``, each model
summing over its own frames). So a model trains to the same weights alone or with any others
(``tests/test_lockstep.py`` checks it bit for bit).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from manipred.features.datamodule import EpochShuffle

_CALLBACKS_OK = {"ModelCheckpoint", "TQDMProgressBar", "RichProgressBar", "ModelSummary", "RichModelSummary",
                 "ConfigToLoggers", "SaveConfigCallback", "LearningRateMonitor"}


@dataclass
class Job:
    """One model to train: a built (``module.net`` not None), untrained module and what its fit would see."""

    module: object
    items: list[dict]
    seed: int  # the EpochShuffle seed (``data.seed``)
    epochs: int
    batch_size: int
    name: str = ""
    start_epoch: int = 0  # continuing a lockstep checkpoint: the epochs it has trained
    optimizer_state: dict | None = None  # and its optimiser's state_dict
    # filled by train(): what the model's Lightning fit would have logged and kept
    history: list[dict] = field(default_factory=list)  # per epoch: train/loss, train/loss_HEAD, train/acc_frame
    optimizer: torch.optim.Optimizer | None = None

    @property
    def batches(self) -> int:
        """Batches (= optimiser steps) per epoch: the DataLoader's, no drop_last."""
        return -(-len(self.items) // self.batch_size)


def why_not(module, trainer=None, datamodule=None) -> str | None:
    """Why ``module`` (with ``trainer``'s settings and ``datamodule``'s batching) cannot train in lockstep; None
    when it can. Read from what the components declare, never from their classes."""
    net = getattr(module, "net", None)
    if net is None or not hasattr(module, "lockstep_reason"):
        return f"{type(module).__name__} declares no lockstep training"
    reason = module.lockstep_reason()
    if reason:
        return reason
    if trainer is not None:
        if trainer.world_size != 1 or trainer.num_devices != 1:
            return "several devices"
        if trainer.accelerator.__class__.__name__ != "CPUAccelerator":
            return f"accelerator {trainer.accelerator.__class__.__name__} (lockstep is measured on the CPU only)"
        if str(trainer.precision) not in ("32-true", "32"):
            return f"precision {trainer.precision}"
        if trainer.gradient_clip_val not in (None, 0, 0.0) or trainer.accumulate_grad_batches != 1:
            return "gradient clipping or accumulation"
        if trainer.max_steps not in (-1, None) or trainer.max_epochs is None or trainer.max_epochs < 0:
            return "max_steps or no max_epochs"
        if trainer.limit_train_batches not in (1.0, None):
            return "limit_train_batches"
        for cb in trainer.callbacks:
            if type(cb).__name__ not in _CALLBACKS_OK:
                return f"callback {type(cb).__name__}"
            if type(cb).__name__ == "ModelCheckpoint" and cb.monitor is not None:
                return "a ModelCheckpoint that monitors a metric (lockstep keeps the last epoch's weights)"
    if datamodule is not None:
        if not hasattr(datamodule, "train_items") or not hasattr(datamodule, "batch_size"):
            return f"data module {type(datamodule).__name__}"
        if getattr(datamodule, "monitor_test_fold", False):
            return "data.monitor_test_fold (per-epoch validation)"
    return None


def schedule(job: Job) -> list[np.ndarray]:
    """Job's batches in order, all epochs: what its Lightning DataLoader (EpochShuffle, no drop_last) yields."""
    sampler = EpochShuffle(len(job.items), job.seed)
    out = []
    for e in range(job.start_epoch, job.epochs):
        sampler.set_epoch(e)
        order = np.asarray(list(sampler), dtype=np.int64)
        out += [order[i:i + job.batch_size] for i in range(0, len(order), job.batch_size)]
    return out


class _Frames:
    """Every sequence's encoder inputs once, as one flat frame tensor (row 0 the padding row), and each job's
    per-item offsets, lengths, targets and forces."""

    def __init__(self, jobs: list[Job]) -> None:
        rows, keys, n_rows = [None], {}, 1
        self.off, self.len, self.items = [], [], []
        dim = None
        for job in jobs:
            off, ln = [], []
            for it in job.items:
                f = it["features"]
                key = (getattr(f, "filename", None) or id(f), f.shape, _inputs_key(job.module.net))
                if key not in keys:
                    arr = _inputs(job.module.net, f)
                    dim = arr.shape[1] if dim is None else dim
                    if arr.shape[1] != dim:
                        raise ValueError(f"sequence {it['meta'].get('seq_id')}: {arr.shape[1]}-d inputs, others {dim}-d")
                    keys[key] = n_rows
                    rows.append(arr)
                    n_rows += len(arr)
                off.append(keys[key])
                ln.append(len(f))
            self.off.append(np.asarray(off, np.int64))
            self.len.append(np.asarray(ln, np.int64))
            self.items.append(job.items)
        rows[0] = np.zeros((1, dim), np.float32)
        self.x = torch.from_numpy(np.concatenate(rows))

    def batch(self, j: int, pick: np.ndarray, B: int) -> tuple[np.ndarray, np.ndarray, dict]:
        """Job j's items ``pick`` in B slots (the encoder's offsets and lengths), and the heads' batch of those
        items alone, at their own longest length, as the model's DataLoader would give it."""
        off, ln = np.zeros(B, np.int64), np.zeros(B, np.int64)
        off[:len(pick)], ln[:len(pick)] = self.off[j][pick], self.len[j][pick]
        items = [self.items[j][i] for i in pick]
        own = ln[:len(pick)]
        T = max(int(own.max()), 1)
        forces = np.zeros((len(items), T, np.asarray(items[0]["forces"]).shape[1]), np.float32)
        for b, it in enumerate(items):
            forces[b, :len(it["forces"])] = it["forces"]
        return off, ln, {"mask": torch.arange(T)[None, :] < torch.from_numpy(own)[:, None],
                         "forces": torch.from_numpy(forces), "lengths": torch.from_numpy(own),
                         "class_mask": torch.from_numpy(np.stack([np.asarray(it["class_mask"], bool) for it in items])),
                         "target": torch.tensor([int(it["target"]) for it in items]),
                         "has_forces": torch.tensor([bool(it["has_forces"]) for it in items])}


def _inputs_key(net):
    """Nets whose encoder inputs are the same function of the raw features (the same frozen force stage) share
    one copy of them; each net's normalisation is folded into its first layer (``_affine``), not into a copy."""
    stage = getattr(net, "force_stage", None)
    if stage is None:
        return None
    return tuple((k, float(v.double().sum()), tuple(v.shape)) for k, v in stage.state_dict().items())


def _affine(net, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, shift) of width ``width`` such that the net's encoder input is ``raw * scale + shift``: its
    normalisation of the feature channels; appended forces pass unchanged."""
    norm = getattr(net, "norm", None)
    scale, shift = torch.ones(width), torch.zeros(width)
    if norm is not None:
        d = len(norm.mean)
        scale[:d] = 1 / norm.std
        shift[:d] = -norm.mean / norm.std
    return scale, shift


def _inputs(net, features) -> np.ndarray:
    """The raw encoder input of one sequence: the features, V+F: with the frozen stage's forces appended."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        x = torch.from_numpy(np.asarray(features, dtype=np.float32))
    stage = getattr(net, "force_stage", None)
    if stage is None:
        return np.ascontiguousarray(x.numpy())
    from manipred.models.network import append_forces

    with torch.inference_mode():
        return np.ascontiguousarray(append_forces(x[None], stage(x[None], None, None)["force"])[0].float().numpy())


class _EpochMeans:
    """Each model's training means per epoch, as ``ManipulationModule.on_train_epoch_end`` logs them."""

    def __init__(self, job: Job) -> None:
        self.job, self.sums = job, {}

    def add(self, loss, parts: dict, out: dict, batch: dict, n: int) -> None:
        s = self.sums
        for k, v in (("", loss), *parts.items()):
            s[k] = s.get(k, 0.0) + float(v) * n
        s["_n"] = s.get("_n", 0) + n
        if "action" in out:
            m = batch["mask"]
            ok = out["action"].detach().argmax(-1)[m] == batch["target"][:, None].expand(m.shape)[m]
            s["_ok"], s["_frames"] = s.get("_ok", 0) + int(ok.sum()), s.get("_frames", 0) + int(ok.numel())

    def close(self) -> None:
        s, self.sums = self.sums, {}
        logs = {f"train/loss{'_' + k if k else ''}": v / s["_n"] for k, v in s.items() if not k.startswith("_")}
        if s.get("_frames"):
            logs["train/acc_frame"] = s["_ok"] / s["_frames"]
        self.job.history.append(logs)


def _shared_optimizers(jobs: list[Job]) -> list[tuple[torch.optim.Optimizer, set[int]]]:
    """(optimiser, the jobs it steps): the param groups of one optimiser class with the same settings (lr,
    betas, ...) become one ``foreach`` optimiser of that class over all of them, so a step is a few calls instead
    of a Python loop per model and tensor. ``foreach`` computes each tensor on its own, bit for bit as the
    per-tensor loop does (not ``fused``, whose rounding differs), so a model trains the same beside any others.
    Each parameter's state dict is its own optimiser's (shared, not copied): its checkpoint holds it."""
    merged: dict[tuple, tuple[type, dict, list]] = {}
    for j, job in enumerate(jobs):
        opt = job.optimizer
        for group in opt.param_groups:
            settings = {k: v for k, v in group.items() if k != "params"}
            key = (type(opt), repr(sorted(settings.items())))
            merged.setdefault(key, (type(opt), settings, []))[2].extend((p, j) for p in group["params"])
    out = []
    for cls, settings, params in merged.values():
        shared = None
        if "foreach" in settings and not settings.get("fused") and not settings.get("differentiable"):
            try:
                shared = cls([{"params": [p for p, _ in params], **settings, "foreach": True}])
            except TypeError:  # a class that needs more than its param groups to be built
                pass
        if shared is None:
            out += [(jobs[j].optimizer, {j}) for j in dict.fromkeys(j for _, j in params)]
            continue
        for p, j in params:
            shared.state[p] = jobs[j].optimizer.state[p]
        out.append((shared, {j for _, j in params}))
    return out


def train(jobs: list[Job], progress=None) -> None:
    """Train every job's module in place, as its own Lightning fit would. ``progress(done, total)``: called
    after every step with the model-steps done and to do."""
    if not jobs:
        return
    kind = type(jobs[0].module.net.encoder)
    for job in jobs:
        reason = why_not(job.module)
        if reason:
            raise ValueError(f"lockstep: {job.name or 'a model'}: {reason}")
        if type(job.module.net.encoder) is not kind or job.batch_size != jobs[0].batch_size:
            raise ValueError("lockstep: the models differ in encoder or batch size")
    for job in jobs:  # what the model fits from its own training items (normalisation), as its Lightning fit does
        if hasattr(job.module.net, "fit_data") and not job.start_epoch:
            job.module.net.fit_data([it["features"] for it in job.items])
    data = _Frames(jobs)
    plans = [schedule(job) for job in jobs]
    totals = np.array([len(p) for p in plans])
    B = jobs[0].batch_size
    means = [_EpochMeans(job) for job in jobs]
    for job in jobs:
        job.history = []
        job.module.net.train()
        job.optimizer = job.module.configure_optimizers()
        if job.optimizer_state:
            job.optimizer.load_state_dict(job.optimizer_state)
    optimizers = _shared_optimizers(jobs)
    live = [j for j in range(len(jobs)) if totals[j] > 0]
    step = 0
    while live:
        picks = [plans[j][step] for j in live]
        batches = [data.batch(j, p, B) for j, p in zip(live, picks)]
        off = torch.from_numpy(np.stack([b[0] for b in batches]))
        ln = torch.from_numpy(np.stack([b[1] for b in batches]))
        nets = [jobs[j].module.net for j in live]
        affine = [_affine(n, data.x.shape[1]) for n in nets]
        hs = kind.stacked_forward([n.encoder for n in nets], data.x, off, ln, max(int(ln.max()), 1),
                                  (torch.stack([a[0] for a in affine]), torch.stack([a[1] for a in affine])))
        total = 0.0
        for k, j in enumerate(live):
            module, batch = jobs[j].module, batches[k][2]
            out = module.net.head_outputs(hs[k][:len(picks[k])], batch["class_mask"])
            loss, parts = module.loss(out, batch)
            means[j].add(loss.detach(), {h: v.detach() for h, v in parts.items()}, out, batch, len(picks[k]))
            total = total + loss
        stepping = [opt for opt, owners in optimizers if not owners.isdisjoint(live)]
        for opt in stepping:  # a finished model's gradients are None: a shared optimiser skips it
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in stepping:
            opt.step()
        step += 1
        for j in live:
            if step % jobs[j].batches == 0:
                means[j].close()
        if progress is not None:
            progress(int(np.minimum(totals, step).sum()), int(totals.sum()))
        live = [j for j in live if totals[j] > step]
