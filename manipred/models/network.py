"""The plain network (knows nothing of training): encoder + named per-frame heads."""
from __future__ import annotations

import inspect
import mmap
import os

import numpy as np
import torch
from torch import nn

from manipred.core import registry
from manipred.core.errors import ConfigError
from manipred.models.encoders import Encoder


def build_with_offers(kind: str, spec, offers: dict, where: str | None = None):
    """Build ``spec``, passing each value of ``offers`` only if the factory takes it (``where``: its config key)."""
    factory, kwargs, _ = registry.split_spec(kind, spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    extra = {k: v for k, v in offers.items() if k in params and k not in kwargs}
    return registry.build(kind, spec, where=where, **extra)


class ManipulationNet(nn.Module):
    """features B×T×D -> {head name: B×T×out}; ``step`` runs one frame with explicit recurrent state.

    force_stage: V+F (the paper's two-stage model), a frozen ``ManipulationNet`` with a ``force`` head whose clamped
    forces are appended to the features; a sub-module, so its weights stream and export with the rest.
    normalize: standardise each channel with the training split's mean and std (``fit_data``; buffers).
    """

    def __init__(self, input_dim: int, n_classes: int, n_forces: int, encoder, heads: dict,
                 force_stage: "ManipulationNet | None" = None, where: str = "model.init_args",
                 normalize: bool = True) -> None:
        super().__init__()
        extra = 0
        if force_stage is not None:
            if "force" not in force_stage.heads:
                raise ConfigError("force_stage: the network has no force head")
            with torch.no_grad():  # how many forces the stage appends: its force head's output size
                extra = int(force_stage.heads["force"](torch.zeros(1, 1, force_stage.encoder.out_dim)).shape[-1])
        self.encoder = build_with_offers("encoder", encoder, {"input_dim": input_dim + extra}, f"{where}.encoder")
        offers = {"in_dim": self.encoder.out_dim, "n_classes": n_classes, "n_forces": n_forces}
        self.heads = nn.ModuleDict({name: build_with_offers("head", spec, offers, f"{where}.heads.{name}")
                                    for name, spec in heads.items()})
        self.norm = FeatureNorm(input_dim) if normalize else None
        self.force_stage = None
        if force_stage is not None:  # registered last: the trainable parameters keep their order
            self.force_stage = force_stage.requires_grad_(False).eval()

    def train(self, mode: bool = True) -> "ManipulationNet":
        super().train(mode)
        if self.force_stage is not None:  # frozen: dropout etc. of the force stage stay off while training
            self.force_stage.eval()
        return self

    def inputs(self, features: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """The normalised features, and the force stage's forces (the stage reads the raw features)."""
        x = features if self.norm is None else self.norm(features)
        if self.force_stage is None:
            return x
        with torch.no_grad():
            forces = self.force_stage(features, None, lengths)["force"]
        return append_forces(x, forces)

    @torch.no_grad()
    def fit_data(self, sequences) -> None:
        """Before training: the normalisation, then the encoder's ``fit_data`` on the inputs it will see (each T×D)."""
        seqs = list(sequences)
        if self.norm is not None:
            self.norm.fit(seqs)
        if getattr(type(self.encoder), "fit_data", Encoder.fit_data) is not Encoder.fit_data:  # others take nothing
            dev = self.norm.mean.device if self.norm is not None else next(self.parameters()).device
            self.encoder.fit_data([self.inputs(as_tensor(s).to(dev)[None])[0] for s in seqs])

    def forward(self, x: torch.Tensor, class_mask: torch.Tensor | None = None,
                lengths: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        return self.head_outputs(self.encoder(self.inputs(x, lengths), lengths), class_mask)

    def head_outputs(self, h: torch.Tensor, class_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        return {name: head(h, class_mask) for name, head in self.heads.items()}

    def initial_state(self, batch: int, device: torch.device | None = None):
        """The streaming state before a sequence's first frame (the force stage's first, if any)."""
        state = self.encoder.initial_state(batch, device)
        return state if self.force_stage is None else (self.force_stage.initial_state(batch, device), state)

    def step(self, x: torch.Tensor, state, class_mask: torch.Tensor | None = None):
        """One frame B×D -> ({head: B×out}, new state); ``state`` from ``initial_state`` or the last step."""
        if self.force_stage is not None:
            stage_state, state = state
            stage_out, stage_state = self.force_stage.step(x, stage_state)
            x = append_forces(x if self.norm is None else self.norm(x), stage_out["force"])
        elif self.norm is not None:
            x = self.norm(x)
        h, state = self.encoder.step(x, state)
        out = {name: head(h[:, None], class_mask)[:, 0] for name, head in self.heads.items()}
        return out, (state if self.force_stage is None else (stage_state, state))


class FeatureNorm(nn.Module):
    """(x - mean) / std per channel, the statistics of the training frames (identity until ``fit``)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean.to(x.dtype)) / self.std.to(x.dtype))

    def fit(self, sequences) -> None:
        """The statistics of ``sequences`` (each T×D: array, memmap or tensor)."""
        s1 = torch.zeros(len(self.mean), dtype=torch.float64)
        s2, n = torch.zeros_like(s1), 0
        for s in sequences:
            m1, m2, t = _moments(s, len(self.mean))
            s1, s2, n = s1 + m1, s2 + m2, n + t
        if n == 0:
            raise ConfigError("model normalisation: the training split has no frames")
        mean = s1 / n
        std = (s2 / n - mean * mean).clamp_min(0).sqrt()
        self.mean.copy_(mean.float())  # a constant channel keeps std 1: it is only centred
        self.std.copy_(torch.where(std > 1e-6 * (1 + mean.abs()), std, torch.ones_like(std)).float())

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        # checkpoints from before the normalisation existed trained on raw features: identity keeps them exact
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        for k in ("mean", "std"):
            if prefix + k in missing_keys and prefix + k not in state_dict:
                missing_keys.remove(prefix + k)


def _moments(seq, dim: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """(sum, sum of squares, frames) of one sequence in float64. A cached feature file's are kept: the models of
    one plan share their training sequences, so each file is summed once (the same sums)."""
    key = None
    if isinstance(seq, np.memmap) and isinstance(seq.base, mmap.mmap):  # a whole file (a slice keeps its offset)
        st = os.stat(seq.filename)
        key = (seq.filename, seq.offset, seq.shape, seq.strides, str(seq.dtype), st.st_mtime_ns, st.st_size, dim)
        if key in _MOMENTS:
            return _MOMENTS[key]
    d = as_tensor(seq).double().cpu().reshape(-1, dim)
    out = d.sum(0), (d * d).sum(0), len(d)
    if key is not None:
        if len(_MOMENTS) >= _MOMENTS_KEPT:
            _MOMENTS.pop(next(iter(_MOMENTS)))
        _MOMENTS[key] = out
    return out


_MOMENTS: dict[tuple, tuple] = {}
_MOMENTS_KEPT = 2048  # at most 2 × 2048 × D float64 (58 MB for HOG's 1764-d)


def as_tensor(seq) -> torch.Tensor:
    """A T×D sequence (array, memmap or tensor) as a float32 tensor (arrays copied: a memmap may be read-only)."""
    return seq.float() if isinstance(seq, torch.Tensor) else torch.from_numpy(np.array(seq, dtype=np.float32))


def append_forces(features: torch.Tensor, forces: torch.Tensor) -> torch.Tensor:
    """features ...×D and a force stage's forces ...×M -> ...×(D+M), the forces clamped to [0, 1] (their range)."""
    return torch.cat([features, forces.float().clamp(0, 1).to(features.dtype)], dim=-1)
