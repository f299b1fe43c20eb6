"""The plain network (knows nothing of training): encoder + named per-frame heads."""
from __future__ import annotations

import inspect

import torch
from torch import nn

from manipred import registry


def build_with_offers(kind: str, spec, offers: dict):
    """Build ``spec``, passing each framework-supplied value in ``offers`` only if the factory accepts it."""
    factory, kwargs, _ = registry.split_spec(kind, spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    extra = {k: v for k, v in offers.items() if k in params and k not in kwargs}
    return registry.build(kind, spec, **extra)


class ManipulationNet(nn.Module):
    """features B×T×D -> {head name: B×T×out}; ``step`` runs one frame with explicit recurrent state."""

    def __init__(self, input_dim: int, n_classes: int, n_forces: int, encoder, heads: dict) -> None:
        super().__init__()
        self.encoder = build_with_offers("encoder", encoder, {"input_dim": input_dim})
        offers = {"in_dim": self.encoder.out_dim, "n_classes": n_classes, "n_forces": n_forces}
        self.heads = nn.ModuleDict({name: build_with_offers("head", spec, offers) for name, spec in heads.items()})

    def forward(self, x: torch.Tensor, class_mask: torch.Tensor | None = None,
                lengths: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        h = self.encoder(x, lengths)
        return {name: head(h, class_mask) for name, head in self.heads.items()}

    def step(self, x: torch.Tensor, state, class_mask: torch.Tensor | None = None):
        h, state = self.encoder.step(x, state)
        return {name: head(h[:, None], class_mask)[:, 0] for name, head in self.heads.items()}, state
