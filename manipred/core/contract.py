"""The one per-frame output contract: every predictor (neural model, baseline, streaming predictor)
returns ``SequencePrediction`` objects, and the evaluator consumes nothing else."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manipred.core.errors import ManipredError
from manipred.core.io import atomic_path

# A run directory's layout, written by training and read by evaluation: a finished unit's directory holds DONE
# (never trained again); each seed of ``--seeds N`` is a run directory of its own, ``seed_dir``.
DONE = "fold.done"


def seed_dir(run_dir: Path, seed: int | str) -> Path:
    """The run directory of one seed of ``run_dir`` (``seed="*"``: a glob pattern for all of them)."""
    return Path(run_dir) / "seeds" / f"seed_{seed}"

FINGERS = ("ring", "middle", "pointer", "thumb")  # the glove's finger order: force columns everywhere
_OPTIONAL = ("forces", "forces_true")  # per-frame arrays a prediction may lack


def class_name(obj: str, action: str) -> str:
    """The name of ``obj``'s ``action`` as a class: ``"object/action"`` (unique over a dataset)."""
    return f"{obj}/{action}"


def split_class(name: str) -> tuple[str, str]:
    """``(object, action)`` of a class name ``"object/action"``; ``("", name)`` for a name without an object."""
    obj, sep, action = name.partition("/")
    return (obj, action) if sep else ("", name)


@dataclass
class Dims:
    """What a model needs to know about the data to build itself (stored in every checkpoint as
    ``manipred_dims``): the feature size per frame, the class names, the number and names of the fingers."""

    input_dim: int
    class_names: list[str]
    n_forces: int
    fingers: list[str]

    @property
    def n_classes(self) -> int:
        return len(self.class_names)


@dataclass
class SequencePrediction:
    """Per-frame outputs for one sequence (unpadded: T is the sequence's own length).

    probs:        T×C class probabilities over ``class_names`` (rows sum to 1 where ``mask``).
    target:       index of the true class in ``class_names`` (-1 if unknown).
    mask:         T bools, frames that count in metrics (default all).
    forces:       T×M predicted forces (normalised [0,1]) or None.
    forces_true:  T×M ground-truth forces (normalised) or None.
    touch_frame:  frame of hand–object contact, or -1 if unknown.
    meta:         seq_id, subject, object, action and anything else worth keeping.
    """

    seq_id: str
    probs: np.ndarray
    target: int
    class_names: list[str]
    touch_frame: int = -1
    mask: np.ndarray | None = None
    forces: np.ndarray | None = None
    forces_true: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.probs = np.asarray(self.probs, dtype=np.float64)
        if self.probs.ndim != 2 or self.probs.shape[1] != len(self.class_names):
            raise ValueError(f"{self.seq_id}: probs must be T×{len(self.class_names)}, got {self.probs.shape}")
        T = self.probs.shape[0]
        _check_finite(self.seq_id, "probs", self.probs)
        self.mask = np.ones(T, bool) if self.mask is None else np.asarray(self.mask, bool)
        if self.mask.shape != (T,):
            raise ValueError(f"{self.seq_id}: mask must have {T} entries, got {self.mask.shape}")
        for name in _OPTIONAL:
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=np.float64)
                if v.ndim != 2 or v.shape[0] != T:
                    raise ValueError(f"{self.seq_id}: {name} must be T×M with T={T}, got {v.shape}")
                if name == "forces":
                    _check_finite(self.seq_id, name, v)
                setattr(self, name, v)

    @property
    def n_frames(self) -> int:
        return self.probs.shape[0]

    @property
    def labels(self) -> np.ndarray:
        return self.probs.argmax(1)


def _check_finite(seq_id: str, name: str, v: np.ndarray) -> None:
    """A model that outputs NaN/inf (diverged training, a degenerate fit, NaN features) must not yield metrics."""
    bad = ~np.isfinite(v)
    if bad.any():
        t = int(np.flatnonzero(bad.reshape(len(v), -1).any(1))[0])
        raise ManipredError(f"sequence {seq_id}: the predicted {name} hold NaN or inf (from frame {t}); the model "
                            "or its input features are broken (NaN features, a diverged or degenerate fit)")


def save_predictions(preds: list[SequencePrediction], path: str | Path) -> None:
    """Write predictions to one ``.npz`` atomically (temp file + rename)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    index = []
    for i, p in enumerate(preds):
        arrays[f"{i}_probs"] = p.probs.astype(np.float32)
        arrays[f"{i}_mask"] = p.mask
        for name in _OPTIONAL:
            if getattr(p, name) is not None:
                arrays[f"{i}_{name}"] = getattr(p, name).astype(np.float32)
        index.append({"seq_id": p.seq_id, "target": int(p.target), "class_names": list(p.class_names),
                      "touch_frame": int(p.touch_frame), "meta": p.meta})
    arrays["index"] = np.array(json.dumps(index))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def load_predictions(path: str | Path) -> list[SequencePrediction]:
    with np.load(path, allow_pickle=False) as z:
        return [SequencePrediction(
            seq_id=rec["seq_id"], probs=z[f"{i}_probs"], target=rec["target"], class_names=rec["class_names"],
            touch_frame=rec["touch_frame"], mask=z[f"{i}_mask"], meta=rec["meta"],
            **{name: z[f"{i}_{name}"] if f"{i}_{name}" in z else None for name in _OPTIONAL})
            for i, rec in enumerate(json.loads(str(z["index"])))]
