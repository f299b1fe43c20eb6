"""The plain network (knows nothing of training): encoder + named per-frame heads."""
from __future__ import annotations

import inspect

import torch
from torch import nn

from manipred.core import registry
from manipred.core.errors import ConfigError


def build_with_offers(kind: str, spec, offers: dict, where: str | None = None):
    """Build ``spec``, passing each framework-supplied value in ``offers`` only if the factory accepts it;
    ``where``: the spec's config key, for messages."""
    factory, kwargs, _ = registry.split_spec(kind, spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    extra = {k: v for k, v in offers.items() if k in params and k not in kwargs}
    return registry.build(kind, spec, where=where, **extra)


class ManipulationNet(nn.Module):
    """features B×T×D -> {head name: B×T×out}; ``step`` runs one frame with explicit recurrent state.

    force_stage: V+F (the paper's two-stage model), a trained force network (a ``ManipulationNet`` with a
    ``force`` head) that is frozen (no gradients, always in eval mode): its clamped per-frame forces are
    appended to the features (``inputs``), so the encoder sees D + M inputs. It is a sub-module, so its
    weights are in this network's state dict and it steps, streams and exports with the rest.
    """

    def __init__(self, input_dim: int, n_classes: int, n_forces: int, encoder, heads: dict,
                 force_stage: "ManipulationNet | None" = None, where: str = "model.init_args") -> None:
        super().__init__()
        extra = 0
        if force_stage is not None:
            if "force" not in force_stage.heads:
                raise ConfigError("force_stage: the network has no force head")
            extra = stage_forces(force_stage)
        self.encoder = build_with_offers("encoder", encoder, {"input_dim": input_dim + extra}, f"{where}.encoder")
        offers = {"in_dim": self.encoder.out_dim, "n_classes": n_classes, "n_forces": n_forces}
        self.heads = nn.ModuleDict({name: build_with_offers("head", spec, offers, f"{where}.heads.{name}")
                                    for name, spec in heads.items()})
        self.force_stage = None
        if force_stage is not None:  # registered last: the trainable parameters keep their order
            self.force_stage = force_stage.requires_grad_(False).eval()

    def train(self, mode: bool = True) -> "ManipulationNet":
        super().train(mode)
        if self.force_stage is not None:  # frozen: dropout etc. of the force stage stay off while training
            self.force_stage.eval()
        return self

    def inputs(self, features: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """What the encoder sees: the features, with the force stage's clamped forces appended when there is one."""
        if self.force_stage is None:
            return features
        with torch.no_grad():
            forces = self.force_stage(features, None, lengths)["force"]
        return append_forces(features, forces)

    def forward(self, x: torch.Tensor, class_mask: torch.Tensor | None = None,
                lengths: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        return self.head_outputs(self.encoder(self.inputs(x, lengths), lengths), class_mask)

    def head_outputs(self, h: torch.Tensor, class_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The heads on the encoder's output B×T×H."""
        return {name: head(h, class_mask) for name, head in self.heads.items()}

    def initial_state(self, batch: int, device: torch.device | None = None):
        """The streaming state before a sequence's first frame: the encoder's (and the force stage's first)."""
        state = self.encoder.initial_state(batch, device)
        return state if self.force_stage is None else (self.force_stage.initial_state(batch, device), state)

    def step(self, x: torch.Tensor, state, class_mask: torch.Tensor | None = None):
        """One frame B×D -> ({head: B×out}, new state); ``state`` from ``initial_state`` or the last step."""
        if self.force_stage is not None:
            stage_state, state = state
            stage_out, stage_state = self.force_stage.step(x, stage_state)
            x = append_forces(x, stage_out["force"])
        h, state = self.encoder.step(x, state)
        out = {name: head(h[:, None], class_mask)[:, 0] for name, head in self.heads.items()}
        return out, (state if self.force_stage is None else (stage_state, state))


def append_forces(features: torch.Tensor, forces: torch.Tensor) -> torch.Tensor:
    """features ...×D and a force stage's forces ...×M -> ...×(D+M), the forces clamped to [0, 1] (their range)."""
    return torch.cat([features, forces.float().clamp(0, 1).to(features.dtype)], dim=-1)


def stage_forces(stage: nn.Module) -> int:
    """How many forces a force stage appends (its force head's output size)."""
    head = stage.heads["force"]
    with torch.no_grad():
        return int(head(torch.zeros(1, 1, stage.encoder.out_dim)).shape[-1])
