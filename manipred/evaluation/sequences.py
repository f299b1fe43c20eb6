"""What the metrics derive once per sequence (``Seq``), and the helpers they share: grouping by object or
class, NaN-aware means, plain-JSON conversion."""
from __future__ import annotations

import math
import warnings
from typing import Any, Iterable

import numpy as np

from manipred.core.contract import SequencePrediction, class_name, split_class
from manipred.evaluation.scores import entropy


class Seq:
    def __init__(self, p: SequencePrediction) -> None:
        self.p = p
        self.T = p.n_frames
        self.valid = p.mask
        self.n_valid = int(self.valid.sum())
        names = list(p.class_names)
        self.labelled = 0 <= p.target < len(names)
        meta = p.meta or {}
        if self.labelled:
            self.true_name = names[p.target]
        elif meta.get("object") is not None and meta.get("action") is not None:
            self.true_name = class_name(meta["object"], meta["action"])
        else:
            self.true_name = "unknown"
        true_obj = split_class(self.true_name)[0]
        self.obj = true_obj or str(meta.get("object", "all"))
        self.obj_classes = [c for c in names if true_obj and split_class(c)[0] == true_obj] or names
        self.pred_names = np.asarray(names, dtype=object)[p.probs.argmax(1)]
        self.correct = self.pred_names == self.true_name  # T bools (meaningful only if labelled)
        self.ent = entropy(p.probs)
        self.log_k = math.log(len(self.obj_classes)) if len(self.obj_classes) > 1 else 1.0
        t = int(p.touch_frame)
        self.touch = t if 0 <= t < self.T else None


def mean_of(x: Iterable[float]) -> float | None:
    a = np.asarray(list(x), dtype=np.float64)
    a = a[~np.isnan(a)]
    return float(a.mean()) if a.size else None


def nan_mean(a: np.ndarray, axis: int) -> np.ndarray:
    """Mean over ``axis`` ignoring NaN; NaN (without a warning) where there is no value."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis)


def nanmean_rows(rows: list[np.ndarray]) -> tuple[list, list]:
    """Point-wise mean over rows, ignoring NaN; returns (means with None, counts)."""
    if not rows:
        return [], []
    a = np.vstack(rows)
    return plain(nan_mean(a, 0)), (~np.isnan(a)).sum(0).tolist()


def plain(o: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (plain JSON)."""
    if isinstance(o, dict):
        return {str(k): plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return plain(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    return o


def group_by(seqs: list[Seq], key: str) -> dict[str, list[Seq]]:
    """Group by object or by true class name, in order of first appearance in the class lists."""
    order = dict.fromkeys(split_class(c)[0] or "all" if key == "obj" else c for s in seqs for c in s.p.class_names)
    out: dict[str, list[Seq]] = {}
    for s in seqs:
        out.setdefault(s.obj if key == "obj" else s.true_name, []).append(s)
    return {**{k: out[k] for k in order if k in out}, **out}  # unknown groups last


def pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return None
    import torch
    from torchmetrics.functional import pearson_corrcoef

    return float(pearson_corrcoef(torch.as_tensor(a), torch.as_tensor(b)))
