"""Turn a batch's per-frame outputs into ``SequencePrediction`` objects (shared by models and baselines)."""
from __future__ import annotations

import numpy as np
import torch

from manipred.contract import SequencePrediction


def batch_predictions(batch: dict, probs: torch.Tensor | np.ndarray | None, forces, class_names: list[str]
                      ) -> list[SequencePrediction]:
    """probs: B×T×C (or None when the model has no action head: then uniform); forces: B×T×M or None."""
    out = []
    lengths = batch["lengths"].tolist()
    for b, meta in enumerate(batch["meta"]):
        n = lengths[b]
        p = _np(probs[b, :n]) if probs is not None else np.full((n, len(class_names)), 1.0 / len(class_names))
        out.append(SequencePrediction(
            # no action head: no action prediction to score (target -1 leaves it out of the action metrics)
            seq_id=meta["seq_id"], probs=p, target=int(batch["target"][b]) if probs is not None else -1,
            class_names=class_names,
            touch_frame=int(meta["touch_frame"]),
            forces=_np(forces[b, :n]) if forces is not None else None,
            forces_true=_np(batch["forces"][b, :n]) if (forces is not None and bool(batch["has_forces"][b])) else None,
            meta=dict(meta)))
    return out


def _np(x) -> np.ndarray:
    return x.detach().float().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
