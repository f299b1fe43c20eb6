"""Per-frame heads on the encoder's hidden states: action softmax (NLL at every valid frame) and force regression."""
from __future__ import annotations

import torch
from torch import nn

from manipred.core.errors import ConfigError
from manipred.core.registry import register


class Head(nn.Module):
    """``forward(h, class_mask) -> B×T×out``; ``loss(out, batch)`` over valid frames, weighted by ``weight``."""

    weight: float = 1.0


OBJECTIVES = ("frame", "prefix_weighted")


@register("head", "action")
class ActionHead(Head):
    """Logistic regression per frame -> class logits; NLL at every valid frame, no pooling (the paper).

    objective: ``frame`` (the paper's: the mean NLL over all valid frames, so long sequences weigh more) or
    ``prefix_weighted`` (earliness-aware: every sequence weighs the same, and within a sequence frame t of T
    weighs ``1 + early * (1 - t / (T - 1))``, so the first frame counts ``1 + early`` times the last: the short
    prefixes an early decision reads are trained harder).
    """

    def __init__(self, in_dim: int, n_classes: int, weight: float = 1.0, label_smoothing: float = 0.0,
                 objective: str = "frame", early: float = 1.0) -> None:
        super().__init__()
        if objective not in OBJECTIVES:
            raise ConfigError(f"head action: objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
        if not isinstance(early, (int, float)) or isinstance(early, bool) or early < 0:
            raise ConfigError(f"head action: early must be a number >= 0, got {early!r}")
        self.fc = nn.Linear(in_dim, n_classes)
        self.weight, self.label_smoothing = weight, label_smoothing
        self.objective, self.early = objective, float(early)

    def forward(self, h: torch.Tensor, class_mask: torch.Tensor | None = None) -> torch.Tensor:
        logits = self.fc(h)
        if class_mask is not None:  # B×C: restrict to the object's actions (the paper's 5-way per object)
            logits = logits.masked_fill(~class_mask[:, None, :], torch.finfo(logits.dtype).min)
        return logits

    def loss(self, logits: torch.Tensor, batch: dict) -> torch.Tensor:
        mask = batch["mask"]
        tgt = batch["target"][:, None].expand(mask.shape)
        if self.objective == "frame":
            return nn.functional.cross_entropy(logits[mask], tgt[mask], label_smoothing=self.label_smoothing)
        return (prefix_weights(mask, self.early)[mask]
                * nn.functional.cross_entropy(logits[mask], tgt[mask], reduction="none",
                                              label_smoothing=self.label_smoothing)).sum()


def prefix_weights(mask: torch.Tensor, early: float) -> torch.Tensor:
    """B×T weights of ``prefix_weighted``: within each sequence ``1 + early * (1 - t / (T - 1))`` scaled to sum
    to 1/B (every sequence weighs the same; the weights of a batch sum to 1); 0 on padding."""
    length = mask.sum(1, keepdim=True).clamp_min(1).to(torch.float32)
    t = torch.arange(mask.shape[1], device=mask.device, dtype=torch.float32)[None]
    w = (1 + early * (1 - t / (length - 1).clamp_min(1))) * mask
    return w / w.sum(1, keepdim=True).clamp_min(1e-12) / mask.any(1).sum().clamp_min(1)


@register("head", "force")
class ForceHead(Head):
    """Linear regression per frame to the M finger forces (normalised [0,1]); squared error on valid frames."""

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
