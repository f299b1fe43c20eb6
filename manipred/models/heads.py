"""Per-frame heads on the encoder's hidden states: action softmax (NLL at every valid frame) and force regression."""
from __future__ import annotations

import torch
from torch import nn

from manipred.core.registry import register


class Head(nn.Module):
    """``forward(h) -> B×T×out``; ``loss(out, batch) -> scalar`` over valid frames; ``target_key`` names
    the batch entry it learns from (the DataModule provides it)."""

    target_key: str = ""
    weight: float = 1.0


@register("head", "action")
class ActionHead(Head):
    """Logistic regression per frame -> class logits; NLL at every valid frame, no pooling (the paper)."""

    target_key = "target"

    def __init__(self, in_dim: int, n_classes: int, weight: float = 1.0, label_smoothing: float = 0.0) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, n_classes)
        self.weight, self.label_smoothing = weight, label_smoothing

    def forward(self, h: torch.Tensor, class_mask: torch.Tensor | None = None) -> torch.Tensor:
        logits = self.fc(h)
        if class_mask is not None:  # B×C: restrict to the object's actions (the paper's 5-way per object)
            logits = logits.masked_fill(~class_mask[:, None, :], torch.finfo(logits.dtype).min)
        return logits

    def loss(self, logits: torch.Tensor, batch: dict) -> torch.Tensor:
        mask = batch["mask"]
        tgt = batch["target"][:, None].expand(mask.shape)
        return nn.functional.cross_entropy(logits[mask], tgt[mask], label_smoothing=self.label_smoothing)


@register("head", "force")
class ForceHead(Head):
    """Linear regression per frame to the M finger forces (normalised [0,1]); squared error on valid frames."""

    target_key = "forces"

    def __init__(self, in_dim: int, n_forces: int = 4, weight: float = 1.0) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, n_forces)
        self.weight = weight

    def forward(self, h: torch.Tensor, class_mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.fc(h)

    def loss(self, pred: torch.Tensor, batch: dict) -> torch.Tensor:
        mask = batch["mask"] & batch["has_forces"][:, None]
        if not mask.any():
            return pred.sum() * 0.0
        return nn.functional.mse_loss(pred[mask], batch["forces"][mask])
