"""Lockstep training: N independent ``ManipulationModule`` copies trained in one process as stacked weights.

Each model keeps its own items, its own ``EpochShuffle(n, seed)`` order per epoch, its own batches of
``batch_size`` sequences, its own loss (every valid frame, the head losses' weighted sum) and its own Adam
state and step count. What is shared is the arithmetic: every weight is held as one ``N × …`` tensor, the
projection and heads are one batched matmul (``bmm``) for all models, and the recurrent loop runs its 150-odd
small time steps once for all N models instead of once per model; the per-time-step overhead that dominates
a hidden-64 LSTM with batch 10 is paid once. The models never mix: model i's loss depends only on its own
slice of each stacked weight, so the gradient of the summed loss is each model's own gradient, and the
optimiser (Adam/AdamW written out per model, with a per-model step count) is elementwise.

When the models have different numbers of batches (training folds of different sizes, inner folds, other
epoch counts), each walks through its own (epoch, batch) sequence; a model whose sequence has ended is
taken out of the stack (its weights written back), so it neither computes nor steps.

Used by ``crossval`` unless ``--lockstep false``, and by ``fit``'s inner models as ``wanted`` says. Supported (``why_not``): ``ManipulationModule`` itself with an ``lstm``/``gru`` encoder of one layer and no
dropout, ``action``/``force`` heads, Adam or AdamW (no amsgrad), and a plain single-device Lightning loop in
fp32 or ``bf16-mixed`` (no gradient clipping, accumulation, step limits or extra callbacks). Anything else trains
round by round. ``bf16-mixed`` (``train(precision=...)``): the features are held in bf16 and the first layer (the
projection of the 1764-d HOG rows, most of the arithmetic) runs in bf16 as autocast would run it; the recurrence,
the heads, the losses, the weights and Adam stay fp32.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import torch
from manipred.data.datamodule import EpochShuffle
from manipred.models.encoders import GRUEncoder, LSTMEncoder
from manipred.models.heads import ActionHead, ForceHead
from manipred.models.stacked import Rows, stacked_forward, stacked_loss

ENCODERS = ("lstm", "gru")  # the encoder names lockstep trains (LSTMEncoder, GRUEncoder)
PRECISIONS = {"32-true": torch.float32, "32": torch.float32, "bf16-mixed": torch.bfloat16}  # -> the features' dtype
_CALLBACKS_OK = {"ModelCheckpoint", "TQDMProgressBar", "RichProgressBar", "ModelSummary", "RichModelSummary",
                 "ConfigToLoggers", "SaveConfigCallback"}  # ModelCheckpoint: as _checkpoint_ok says


@dataclass
class Job:
    """One model to train: a built (``module.net`` not None), untrained module and what its fit would see."""

    module: object
    items: list[dict]
    seed: int  # the EpochShuffle seed (``data.seed``)
    epochs: int
    batch_size: int
    name: str = ""  # what it is, for messages and tests (crossval: "FOLD: final", "FOLD: inner I")
    # filled by train(): what the model's Lightning fit would have logged and kept
    history: list[dict] = field(default_factory=list)  # per epoch: train/loss, train/loss_HEAD, train/acc_frame
    optimizer_state: dict | None = None  # per weight name: its Adam state (step, exp_avg, exp_avg_sq) at the end

    @property
    def batches(self) -> int:
        """Batches (= optimiser steps) per epoch: the DataLoader's, no drop_last."""
        return -(-len(self.items) // self.batch_size)


# -- what is supported ----------------------------------------------------------------------------------
def optimizer_settings(module) -> dict | None:
    """The module's optimiser as plain settings, or None when it is not a supported Adam/AdamW."""
    try:
        opt = module.optimizer_fn([torch.nn.Parameter(torch.zeros(1))])
    except Exception:
        return None
    if type(opt) not in (torch.optim.Adam, torch.optim.AdamW) or len(opt.param_groups) != 1:
        return None
    g = opt.param_groups[0]
    if g.get("amsgrad") or g.get("maximize") or g.get("differentiable") or isinstance(g["lr"], torch.Tensor):
        return None
    decoupled = type(opt) is torch.optim.AdamW or bool(g.get("decoupled_weight_decay", False))
    return {"lr": float(g["lr"]), "betas": tuple(float(b) for b in g["betas"]), "eps": float(g["eps"]),
            "weight_decay": float(g["weight_decay"]), "decoupled": decoupled}


def why_not(module, trainer=None, datamodule=None, callbacks: bool = True) -> str | None:
    """Why ``module`` (with ``trainer``'s settings and ``datamodule``'s batching) cannot train in lockstep; None
    when it can. ``callbacks``: the trainer's callbacks matter (not for inner fits, which use none)."""
    from manipred.data.datamodule import SequenceDataModule
    from manipred.models.module import ManipulationModule

    if type(module) is not ManipulationModule:
        return f"{type(module).__name__} is not a ManipulationModule"
    net = module.net
    if net is None:
        return "the network is not built"
    enc = net.encoder
    if type(enc) not in (LSTMEncoder, GRUEncoder):
        return f"encoder {type(enc).__name__} (lockstep: {', '.join(ENCODERS)})"
    if enc.layers != 1 or enc.drop.p != 0:
        return "encoder with several layers or dropout"
    if not isinstance(enc.proj, (torch.nn.Linear, torch.nn.Identity)):
        return "encoder projection"
    if getattr(net, "force_stage", None) is not None and not hasattr(net, "inputs"):
        return "force stage without net.inputs"
    for head in net.heads.values():
        if type(head) not in (ActionHead, ForceHead):
            return f"head {type(head).__name__} (lockstep: action, force)"
        if getattr(head, "objective", "frame") != "frame":
            return f"action head objective {head.objective} (lockstep: the plain per-frame loss)"
    if optimizer_settings(module) is None:
        return "optimizer (lockstep: Adam/AdamW without amsgrad)"
    if trainer is not None:
        if trainer.world_size != 1 or trainer.num_devices != 1:
            return "several devices"
        if trainer.accelerator.__class__.__name__ not in ("CPUAccelerator", "CUDAAccelerator"):
            return f"accelerator {trainer.accelerator.__class__.__name__}"
        if str(trainer.precision) not in PRECISIONS:
            return f"precision {trainer.precision}"
        if trainer.gradient_clip_val not in (None, 0, 0.0) or trainer.accumulate_grad_batches != 1:
            return "gradient clipping or accumulation"
        if trainer.max_steps not in (-1, None) or trainer.max_epochs is None or trainer.max_epochs < 0:
            return "max_steps or no max_epochs"
        if trainer.limit_train_batches not in (1.0, None):  # (max_time is a Timer callback: refused below)
            return "limit_train_batches"
        for cb in trainer.callbacks if callbacks else ():
            if type(cb).__name__ not in _CALLBACKS_OK:
                return f"callback {type(cb).__name__}"
            if type(cb).__name__ == "ModelCheckpoint" and not _checkpoint_ok(cb, trainer.max_epochs):
                return "ModelCheckpoint other than the last epoch's (lockstep: monitor null, save_top_k ≤ 1, by epoch)"
    if datamodule is not None:
        if type(datamodule) is not SequenceDataModule:
            return f"data module {type(datamodule).__name__}"
        if datamodule.monitor_test_fold:
            return "data.monitor_test_fold (per-epoch validation)"
    return None


def _checkpoint_ok(cb, epochs: int) -> bool:
    """A ModelCheckpoint whose files after the fit are the last epoch's only, which the lockstep fold's fit
    writes (``manipred.lockstep_fit``); one keeping the best by a metric, several epochs' or by steps/time
    would need checkpoints from inside the training."""
    every = cb._every_n_epochs
    return (cb.monitor is None and cb.save_top_k in (0, 1) and not cb._every_n_train_steps
            and cb._train_time_interval is None and (every == 0 or epochs % every == 0))


def device_of(trainer) -> torch.device:
    return trainer.strategy.root_device if trainer is not None else torch.device("cpu")


def wanted(mode: bool | None, device: torch.device) -> bool:
    """``fit``'s inner tuning models with ``--lockstep``: true/false as given; unset: on a GPU only (on the CPU
    three models gain little over the first build of the LSTM kernel; the suite's spies on inner fits'
    ``training_step`` check the Lightning path). ``crossval`` trains in lockstep unless ``--lockstep false``."""
    return mode is True or (mode is None and torch.device(device).type == "cuda")


# -- the stacked network (manipred.models.stacked) -------------------------------------------------------
def _names(net) -> list[str]:
    return [n for n, p in net.named_parameters() if p.requires_grad and not n.startswith("force_stage.")]


def _signature(module) -> tuple:
    net = module.net
    return (repr(module.encoder_spec), repr(module.heads_spec), repr(optimizer_settings(module)),
            type(net.encoder).__name__, tuple((n, tuple(p.shape)) for n, p in net.named_parameters()
                                              if n in _names(net)))


# -- data: every sequence once, as one tensor -------------------------------------------------------------
class _Frames:
    """All jobs' sequences as one flat frame tensor (row 0 is the padding row) and per-job index arrays."""

    def __init__(self, jobs: list[Job], inputs, device, dtype: torch.dtype = torch.float32) -> None:
        rows, forces, keys = [np.zeros((1, 0), np.float32)], [np.zeros((1, 0), np.float32)], {}
        n_rows, n_force = 1, 1
        self.off, self.len, self.foff, self.target, self.cmask, self.hasf = [], [], [], [], [], []
        dim = m = None
        for j, job in enumerate(jobs):
            off, ln, foff = [], [], []
            for it in job.items:
                f = it["features"]
                key = (getattr(f, "filename", None) or id(f), f.shape, inputs.key(j))
                if key not in keys:
                    arr = inputs(j, it)
                    dim = arr.shape[1] if dim is None else dim
                    if arr.shape[1] != dim:
                        raise ValueError(f"sequence {it['meta'].get('seq_id')}: {arr.shape[1]}-d inputs, others {dim}-d")
                    keys[key] = n_rows
                    rows.append(arr)
                    n_rows += len(arr)
                fr = np.asarray(it["forces"], np.float32)
                m = fr.shape[1] if m is None else m
                off.append(keys[key])
                ln.append(len(f))
                foff.append(n_force)
                forces.append(fr)
                n_force += len(fr)
            self.off.append(torch.tensor(off))
            self.len.append(torch.tensor(ln))
            self.foff.append(torch.tensor(foff))
            self.target.append(torch.tensor([int(it["target"]) for it in job.items]))
            self.cmask.append(torch.from_numpy(np.stack([np.asarray(it["class_mask"], bool) for it in job.items])))
            self.hasf.append(torch.tensor([bool(it["has_forces"]) for it in job.items]))
        rows[0] = np.zeros((1, dim), np.float32)
        forces[0] = np.zeros((1, m), np.float32)
        self.x = torch.from_numpy(np.concatenate(rows)).to(device, dtype)
        self.f = torch.from_numpy(np.concatenate(forces)).to(device)
        self.device = device
        self.buffer = None  # bf16: the first layer's gathered rows (stacked.Rows.buffer), grown as needed

    def batch(self, models: list[int], picks: list[np.ndarray | None], B: int) -> dict:
        """Model ``models[k]``'s batch is its items ``picks[k]`` (None: an empty batch), padded to B rows."""
        N = len(models)
        off = torch.zeros(N, B, dtype=torch.long)
        ln = torch.zeros(N, B, dtype=torch.long)
        foff = torch.zeros(N, B, dtype=torch.long)
        tgt = torch.zeros(N, B, dtype=torch.long)
        cm = torch.ones(N, B, self.cmask[0].shape[1], dtype=torch.bool)
        hf = torch.zeros(N, B, dtype=torch.bool)
        for k, (j, p) in enumerate(zip(models, picks)):
            if p is None:
                continue
            idx = torch.from_numpy(p)
            b = len(p)
            off[k, :b], ln[k, :b], foff[k, :b] = self.off[j][idx], self.len[j][idx], self.foff[j][idx]
            tgt[k, :b], cm[k, :b], hf[k, :b] = self.target[j][idx], self.cmask[j][idx], self.hasf[j][idx]
        T = max(int(ln.max()), 1)
        t = torch.arange(T)
        mask = t[None, None, :] < ln[:, :, None]
        gidx = torch.where(mask, foff[:, :, None] + t, 0)
        d = self.device
        if self.x.dtype == torch.bfloat16:
            need = N * B * T * self.x.shape[1]
            if self.buffer is None or self.buffer.numel() < need:
                self.buffer = self.x.new_empty(need + need // 4)
        rows = Rows(self.x, off.tolist(), ln.tolist(), T, self.buffer)
        return {"features": rows, "forces": self.f[gidx.to(d)], "mask": mask.to(d),
                "target": tgt.to(d), "class_mask": cm.to(d), "has_forces": hf.to(d)}


class _Inputs:
    """The encoder's input per job: the features, or ``net.inputs(features)`` (normalised; V+F: + frozen forces)."""

    def __init__(self, jobs: list[Job]) -> None:
        self.jobs = jobs
        self._keys = {}
        for j, job in enumerate(jobs):
            net = job.module.net
            fixed = [m for m in (getattr(net, "norm", None), getattr(net, "force_stage", None)) if m is not None]
            if not fixed or not hasattr(net, "inputs"):
                self._keys[j] = None
            else:  # same normalisation and frozen stage -> same inputs: kept once
                sd = {k: v for m in fixed for k, v in m.state_dict().items()}
                self._keys[j] = tuple((k, float(v.double().sum()), tuple(v.shape)) for k, v in sd.items())

    def key(self, j: int):
        return self._keys[j]

    def __call__(self, j: int, it: dict) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            x = np.asarray(it["features"], dtype=np.float32)
        if self._keys[j] is None:
            return np.ascontiguousarray(x)
        net = self.jobs[j].module.net
        with torch.inference_mode():
            return net.inputs(torch.from_numpy(x)[None])[0].float().numpy()


# -- weights trained for another process (crossval -> fit) ------------------------------------------------
FORMAT = "manipred-lockstep-2"  # 2: + epochs, batches, history, optimizer


def read_weights(path) -> dict:
    """A ``lockstep.pt`` written by ``manipred.lockstep_cv`` (final and inner models' state dicts, their items)."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise RuntimeError(f"{path}: not a manipred lockstep weights file")
    return state


# -- the schedule and the optimiser -------------------------------------------------------------------
def schedule(job: Job) -> list[np.ndarray]:
    """Job's batches in order, all epochs: what its Lightning DataLoader (EpochShuffle, no drop_last) yields."""
    sampler = EpochShuffle(len(job.items), job.seed)
    out = []
    for e in range(job.epochs):
        sampler.set_epoch(e)
        order = np.asarray(list(sampler), dtype=np.int64)
        out += [order[i:i + job.batch_size] for i in range(0, len(order), job.batch_size)]
    return out


def _optimizer(params: dict[str, torch.Tensor], s: dict, state: dict | None = None) -> torch.optim.Optimizer:
    """torch's own Adam/AdamW over the stacked weights. It is elementwise and every live model steps at every
    step (a model leaves the stack after its last batch), so each model's update is exactly its own Adam's.
    ``state``: the per-weight state to start from (models taken out of the stack: sliced)."""
    cls = torch.optim.AdamW if s["decoupled"] else torch.optim.Adam
    dev = next(iter(params.values())).device
    fused = dev.type in ("cpu", "cuda")
    opt = cls(list(params.values()), lr=s["lr"], betas=s["betas"], eps=s["eps"], weight_decay=s["weight_decay"],
              fused=fused)
    if state:
        for name, p in params.items():
            opt.state[p] = state[name]
    return opt


def _sliced_state(opt: torch.optim.Optimizer, params: dict[str, torch.Tensor], keep: torch.Tensor) -> dict:
    out = {}
    for name, p in params.items():
        st = opt.state.get(p)
        if st:
            out[name] = {k: (v if k == "step" else v[keep]) for k, v in st.items()}
    return out


# -- training -------------------------------------------------------------------------------------------
class _EpochMeans:
    """Each model's training means per epoch, as ``ManipulationModule`` logs them in ``on_train_epoch_end``
    (losses averaged over the epoch's sequences, frame accuracy over its valid frames), into ``Job.history``.
    Summed as tensors; read once per model-epoch, so a step does not wait for them."""

    def __init__(self, jobs: list[Job], heads: dict, device) -> None:
        self.jobs, self.heads = jobs, list(heads)
        self.batches = [job.batches for job in jobs]
        self.sums = torch.zeros(len(jobs), len(self.heads) + 4, device=device)  # loss, heads, n, ok, frames

    def add(self, step: int, live: list[int], picks: list, loss, parts: dict, out: dict, batch: dict) -> None:
        n = torch.tensor([0 if p is None else len(p) for p in picks], dtype=torch.float32, device=loss.device)
        mask = batch["mask"]
        cols = [loss.detach() * n, *(parts[h] * n for h in self.heads), n]
        if "action" in out:
            # the target's logit is the largest: argmax == target unless another class ties it exactly; 10x faster
            # than argmax over a last dimension of a few classes (7 ms a step for 20 HOG models)
            y = out["action"].detach()
            tgt = batch["target"][:, :, None, None].expand(*mask.shape, 1)
            ok = (y.gather(-1, tgt)[..., 0] >= y.amax(-1)) & mask
            cols += [ok.sum((1, 2)).float(), mask.sum((1, 2)).float()]
        else:
            cols += [torch.zeros_like(n), torch.zeros_like(n)]
        self.sums[live] += torch.stack(cols, 1)
        for k, j in enumerate(live):
            if picks[k] is not None and (step + 1) % self.batches[j] == 0:
                self._close(j)

    def _close(self, j: int) -> None:
        v = self.sums[j].tolist()
        self.sums[j] = 0
        H = len(self.heads)
        logs = {"train/loss": v[0] / v[H + 1], **{f"train/loss_{h}": v[1 + i] / v[H + 1] for i, h in enumerate(self.heads)}}
        if v[H + 3]:
            logs["train/acc_frame"] = v[H + 2] / v[H + 3]
        self.jobs[j].history.append(logs)


def _keep_freed_memory() -> None:
    """glibc: serve the step's 5–30 MB temporaries from the heap and keep freed memory instead of returning it
    to the system, so each step does not pay page faults to map its buffers afresh (on the 2-core dev VM a
    fresh 30 MB buffer cost ~2.5× a reused one; a lockstep step of 20 HOG LSTMs 287 vs 349 ms). Process-wide,
    memory stays at its peak; elsewhere (not glibc) nothing happens."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD: glibc's maximum
        libc.mallopt(-1, 1 << 30)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


def train(jobs: list[Job], device: torch.device | str = "cpu", progress=None, precision: str = "32-true") -> None:
    """Train every job's module in place (``module.net``'s parameters), as N separate Lightning fits would.
    ``progress(done, total)``: called after every step with the model-steps done and to do. ``precision``:
    the trainer's (``32-true`` or ``bf16-mixed``)."""
    if not jobs:
        return
    if str(precision) not in PRECISIONS:
        raise ValueError(f"lockstep: precision {precision} (lockstep: {', '.join(PRECISIONS)})")
    device = torch.device(device)
    _keep_freed_memory()
    sig = _signature(jobs[0].module)
    for job in jobs:
        reason = why_not(job.module)
        if reason:
            raise ValueError(f"lockstep: {reason}")
        if _signature(job.module) != sig:
            raise ValueError("lockstep: the models differ in encoder, heads, optimiser or shapes")
    for job in jobs:  # the normalisation from each model's own training items, as its Lightning fit does
        if hasattr(job.module.net, "fit_data"):
            job.module.net.fit_data([it["features"] for it in job.items])
    net0 = jobs[0].module.net
    kind = "lstm" if type(net0.encoder) is LSTMEncoder else "gru"
    heads = dict(net0.heads.items())
    names = _names(net0)
    settings = optimizer_settings(jobs[0].module)
    data = _Frames(jobs, _Inputs(jobs), device, PRECISIONS[str(precision)])
    plans = [schedule(job) for job in jobs]
    totals = np.array([len(p) for p in plans])
    live = [j for j in range(len(jobs)) if totals[j] > 0]
    P = {n: torch.stack([dict(job.module.net.named_parameters())[n].detach() for job in jobs])[live].to(device)
         .requires_grad_(True) for n in names}
    opt = _optimizer(P, settings)
    B = max(job.batch_size for job in jobs)
    means = _EpochMeans(jobs, heads, device)
    for job in jobs:
        job.history, job.optimizer_state = [], None
    step = 0
    while live:
        picks = [plans[j][step] if step < totals[j] else None for j in live]
        batch = data.batch(live, picks, B)
        out = stacked_forward(kind, heads, P, batch["features"], batch["class_mask"])
        parts = {}
        loss = stacked_loss(heads, out, batch, parts)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()
        means.add(step, live, picks, loss, parts, out, batch)
        step += 1
        if progress is not None:
            progress(int(np.minimum(totals, step).sum()), int(totals.sum()))
        done = [k for k, j in enumerate(live) if totals[j] <= step]
        if done:
            _write_back(jobs, live, done, P, opt)
            keep = torch.tensor([k not in done for k in range(len(live))]).to(device)
            state = _sliced_state(opt, P, keep)
            P = {n: p.detach()[keep].requires_grad_(True) for n, p in P.items()}
            opt = _optimizer(P, settings, state)
            live = [j for k, j in enumerate(live) if k not in done]


def _write_back(jobs: list[Job], live: list[int], which: list[int], P: dict, opt: torch.optim.Optimizer) -> None:
    """Models ``live[k]``, k in ``which``, have finished: their weights into their modules, their Adam state
    (the stack's step count is every live model's: all start together and step at every step) into the job."""
    with torch.no_grad():
        for k in which:
            job = jobs[live[k]]
            params = dict(job.module.net.named_parameters())
            for n, p in P.items():
                params[n].copy_(p[k].to(params[n].device))
            job.optimizer_state = {n: {key: (v if key == "step" else v[k]).detach().cpu().clone()
                                       for key, v in opt.state[p].items()} for n, p in P.items() if opt.state.get(p)}
