"""The interface both classical baselines implement, and the PCA step and plain-data state they share.

``PCAStep`` (the paper: "a dimension reduction step ... to 128 dimensions using PCA") fits on the pooled
training frames (a seeded subsample of ``max_frames`` when there are more) and divides by one global scalar,
so the average component variance is 1: the HMM's absolute ``min_covar`` then means the same at any feature
scale. ``state_dict()`` is plain data (no sklearn or hmmlearn objects), rebuilt without refitting.
"""
from __future__ import annotations

import inspect
import logging
import numbers
import warnings
from typing import Any

import numpy as np
from sklearn.decomposition import PCA

from manipred.core.errors import ConfigError, DataError, ManipredError

STATE_VERSION = 1
log = logging.getLogger("manipred.models.baselines")


class DegenerateFitError(ManipredError):
    """A baseline still degenerate after the regularisation allowed: its predictions would only look like a result."""

    def __init__(self, baseline: str, reason: str, class_index: int | None = None,
                 class_names: list[str] | None = None) -> None:
        self.baseline, self.reason, self.class_index, self.class_names = baseline, reason, class_index, class_names
        what = "the fit"
        if class_index is not None:
            name = class_names[class_index] if class_names and class_index < len(class_names) else class_index
            what = f"the model of class {name!r}"
        super().__init__(f"baseline {baseline!r}: {what} is degenerate ({reason})")

    def __reduce__(self):  # picklable, so it crosses from a worker process (the HMM's parallel class fits)
        return DegenerateFitError, (self.baseline, self.reason, self.class_index, self.class_names)

    def named(self, class_names: list[str]) -> "DegenerateFitError":
        """The same error, naming the class by its label."""
        return DegenerateFitError(self.baseline, self.reason, self.class_index, class_names)


class SequenceBaseline:
    """Fitted on training sequences only (T_i×D features, a class index each, optionally ``allowed``: a bool
    C-vector per sequence, the per-object restriction, each target allowed); ``predict_frames(seq, allowed)``
    gives T×C causal probabilities (row t from frames 0..t, 0 outside ``allowed``, rows summing to 1).
    Subclasses implement ``fit``, ``predict_frames`` and ``_fitted_state``/``_load_fitted`` (their part of the
    state), and keep each constructor argument as an attribute of its name (``get_params``)."""

    name: str = "baseline"

    def __init__(self, pca_components: int = 128, pca_max_frames: int | None = 20000, random_state: int = 0) -> None:
        self.n_classes_: int | None = None
        self.feature_dim_: int | None = None
        self.pca_: PCAStep | None = None
        self.pca_components = check_positive_int(self.name, "pca_components", pca_components)
        self.pca_max_frames = None if pca_max_frames is None else check_positive_int(self.name, "pca_max_frames",
                                                                                     pca_max_frames)
        self.random_state = int(random_state)

    def get_params(self) -> dict:
        """The constructor arguments."""
        return {k: getattr(self, k) for k in inspect.signature(type(self).__init__).parameters if k != "self"}

    def fit(self, sequences: list[np.ndarray], targets: list[int], n_classes: int,
            allowed: list[np.ndarray] | None = None) -> "SequenceBaseline":
        raise NotImplementedError

    def predict_frames(self, seq: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def predict_sequence(self, seq: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
        """Whole-sequence decision: the causal output at the last frame (it has seen every frame)."""
        return self.predict_frames(seq, allowed)[-1]

    def state_dict(self) -> dict:
        """Plain data; ``load_state_dict`` round-trips it to identical predictions."""
        self._check_fitted()
        return {"baseline": self.name, "version": STATE_VERSION, "params": self.get_params(),
                "n_classes": self.n_classes_, "feature_dim": self.feature_dim_, "pca": self.pca_.state_dict(),
                **self._fitted_state()}

    def load_state_dict(self, d: dict) -> None:
        if d.get("baseline") != self.name:
            raise ValueError(f"state is for baseline {d.get('baseline')!r}, not {self.name!r}")
        self.__init__(**d["params"])
        self.pca_ = PCAStep.from_state_dict(d["pca"])
        self.n_classes_, self.feature_dim_ = int(d["n_classes"]), int(d["feature_dim"])
        self._load_fitted(d)

    def _check_fit_inputs(self, sequences, targets, n_classes, allowed):
        """(sequences, targets, n_classes, the PCA step fitted on the sequences), checked."""
        self.feature_dim_ = None  # a refit may change the feature size
        if int(n_classes) < 2:
            raise ValueError(f"{self.name}: n_classes must be >= 2, got {n_classes}")
        n_classes = int(n_classes)
        if len(sequences) == 0:
            raise ValueError(f"{self.name}: fit needs at least one training sequence")
        if len(sequences) != len(targets):
            raise ValueError(f"{self.name}: {len(sequences)} sequences but {len(targets)} targets")
        seqs = [self._as_seq(s, i) for i, s in enumerate(sequences)]
        for i, s in enumerate(seqs):
            if not np.isfinite(s).all():
                raise DataError(f"{self.name}: training sequence {i} holds NaN or inf features")
        dims = {s.shape[1] for s in seqs}
        if len(dims) != 1:
            raise ValueError(f"{self.name}: sequences have different feature dims {sorted(dims)}")
        y = np.asarray(targets, dtype=np.int64).reshape(-1)
        if y.min() < 0 or y.max() >= n_classes:
            raise ValueError(f"{self.name}: targets must lie in [0, {n_classes}), got [{y.min()}, {y.max()}]")
        if len(np.unique(y)) < 2:
            raise ValueError(f"{self.name}: training data holds a single class ({y[0]}); need at least two")
        if allowed is not None:
            if len(allowed) != len(seqs):
                raise ValueError(f"{self.name}: {len(seqs)} sequences but {len(allowed)} allowed masks")
            for i, a in enumerate(allowed):
                a = self._as_mask(a, n_classes)
                if not a[y[i]]:
                    raise ValueError(f"{self.name}: sequence {i} has target {y[i]} outside its allowed classes")
        pca = PCAStep(self.pca_components, self.pca_max_frames, self.random_state).fit(seqs, self.name)
        return seqs, y, n_classes, pca

    def _as_seq(self, s, i: int | str = "") -> np.ndarray:
        s = np.asarray(s)
        if s.ndim != 2 or s.shape[0] == 0:
            raise ValueError(f"{self.name}: sequence {i} must be T×D with T >= 1, got shape {s.shape}")
        if not np.issubdtype(s.dtype, np.floating):
            s = s.astype(np.float64)
        if self.feature_dim_ is not None and s.shape[1] != self.feature_dim_:
            raise ValueError(f"{self.name}: sequence {i} has {s.shape[1]} features, fitted on {self.feature_dim_}")
        return s

    @staticmethod
    def _as_mask(allowed, n_classes: int) -> np.ndarray:
        if allowed is None:
            return np.ones(n_classes, bool)
        a = np.asarray(allowed)
        if a.shape != (n_classes,):
            raise ValueError(f"allowed must be a bool vector of {n_classes} classes, got shape {a.shape}")
        a = a.astype(bool)
        if not a.any():
            raise ValueError("allowed admits no class")
        return a

    def _check_fitted(self) -> None:
        if self.n_classes_ is None:
            raise RuntimeError(f"{self.name}: not fitted (call fit or load_state_dict first)")


class PCAStep:
    """PCA fitted on (a subsample of) training frames, then a global rescale (module docstring)."""

    def __init__(self, n_components: int = 128, max_frames: int | None = 20000, random_state: int = 0):
        self.n_components = int(n_components)
        self.max_frames = None if max_frames is None else int(max_frames)
        self.random_state = int(random_state)
        self.pca_: PCA | None = None
        self.scale_: float = 1.0
        self.n_fit_frames_: int = 0

    @property
    def n_components_(self) -> int:
        return int(self.pca_.n_components_)

    def fit(self, sequences: list[np.ndarray], owner: str = "pca") -> "PCAStep":
        """``owner``: the baseline's name, for the messages (too few frames, features that do not vary)."""
        lengths = np.array([len(s) for s in sequences])
        total = int(lengths.sum())
        if self.max_frames is not None and total > self.max_frames:
            rng = np.random.default_rng(self.random_state)
            pick = np.sort(rng.choice(total, size=self.max_frames, replace=False))
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            seq_of = np.searchsorted(starts, pick, side="right") - 1
            X = np.stack([sequences[j][p - starts[j]] for j, p in zip(seq_of, pick)])
        else:
            X = np.concatenate(sequences, axis=0)
        n = min(self.n_components, X.shape[0], X.shape[1])
        self.pca_ = PCA(n_components=n, svd_solver="auto", random_state=self.random_state)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # zero-variance columns in tiny fits
            self.pca_.fit(X)
        canonicalize(self.pca_)
        ev = np.asarray(self.pca_.explained_variance_, dtype=np.float64)
        if not (np.isfinite(self.pca_.components_).all() and np.isfinite(ev).all()):
            raise DegenerateFitError(owner, "the PCA step has NaN or inf components")
        if not ev.size or ev.max() <= 0:
            raise DegenerateFitError(owner, f"the training features do not vary (all {X.shape[0]} PCA "
                                            "training frames are identical)")
        if n < min(self.n_components, X.shape[1]):
            log.warning(f"{owner}: PCA keeps {n} of {min(self.n_components, X.shape[1])} components, "
                        f"there are only {X.shape[0]} training frames")
        self.scale_ = float(np.sqrt(float(ev.mean())))  # > 0: the variances are finite, >= 0, not all 0
        self.n_fit_frames_ = int(X.shape[0])
        return self

    def transform(self, seq: np.ndarray) -> np.ndarray:
        return np.asarray(self.pca_.transform(seq), dtype=np.float64) / self.scale_

    def state_dict(self) -> dict:
        return {"n_components": self.n_components, "max_frames": self.max_frames,
                "random_state": self.random_state, "scale": self.scale_, "n_fit_frames": self.n_fit_frames_,
                "pca": estimator_state(self.pca_)}

    @classmethod
    def from_state_dict(cls, d: dict) -> "PCAStep":
        step = cls(d["n_components"], d["max_frames"], d["random_state"])
        step.pca_ = estimator_from_state(PCA, d["pca"])
        step.scale_ = float(d["scale"])
        step.n_fit_frames_ = int(d["n_fit_frames"])
        return step


def _is_plain(v: Any) -> bool:
    if v is None or isinstance(v, (str, bool, numbers.Number, np.generic)):
        return True
    if isinstance(v, np.ndarray):
        return v.dtype != object
    if isinstance(v, (list, tuple)):
        return all(_is_plain(x) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _is_plain(x) for k, x in v.items())
    return False


def estimator_state(est: Any, skip: tuple[str, ...] = ()) -> dict:
    """Constructor params + fitted attributes of an sklearn-style estimator, as plain data.

    Attributes in ``skip`` are dropped (e.g. hmmlearn's ``monitor_``, a training log); any other
    non-plain attribute is an error, so nothing unpicklable or object-typed slips into a checkpoint.
    """
    params = est.get_params(deep=False)
    attrs = {}
    for k, v in vars(est).items():
        if k in params or k in skip:
            continue
        if not _is_plain(v):
            raise TypeError(f"{type(est).__name__}.{k} is not plain data ({type(v).__name__})")
        attrs[k] = v
    for k, v in params.items():
        if not _is_plain(v):
            raise TypeError(f"{type(est).__name__} param {k} is not plain data ({type(v).__name__})")
    return {"class": f"{type(est).__module__}.{type(est).__name__}", "params": dict(params), "attrs": attrs}


def estimator_from_state(cls: type, d: dict) -> Any:
    want = f"{cls.__module__}.{cls.__name__}"
    if d.get("class") != want:
        raise ValueError(f"state holds a {d.get('class')!r}, expected {want!r}")
    est = cls(**d["params"])
    for k, v in d["attrs"].items():
        setattr(est, k, np.array(v, order="C", copy=True) if isinstance(v, np.ndarray) else v)
    return est


def canonicalize(est: Any) -> Any:
    """Make every fitted array attribute C-contiguous in place, so a live model and one restored by
    ``estimator_from_state`` (always C-contiguous) take the same BLAS paths -> bit-identical outputs."""
    for k, v in list(vars(est).items()):
        if isinstance(v, np.ndarray) and not v.flags["C_CONTIGUOUS"]:
            setattr(est, k, np.ascontiguousarray(v))
    return est


def restricted_softmax(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Row-wise softmax over the columns where ``mask``; other columns 0. -inf logits get 0; a row whose
    allowed logits are all -inf becomes uniform over the allowed classes. NaN or +inf logits give NaN rows (a
    broken model), which ``SequencePrediction`` rejects, instead of a uniform row that looks like an answer."""
    z = np.where(mask[None, :], logits, -np.inf)
    m = z.max(axis=1, keepdims=True)
    bad = np.isneginf(m[:, 0])
    m[bad] = 0.0
    with np.errstate(invalid="ignore", under="ignore"):
        e = np.exp(z - m)
    e[bad] = mask.astype(np.float64)
    return e / e.sum(axis=1, keepdims=True)


def check_positive_int(label: str, name: str, v: Any, minimum: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < minimum:
        raise ConfigError(f"baseline {label!r}: {name} must be an integer >= {minimum}, got {v!r}")
    return int(v)


def check_choice(label: str, name: str, v: Any, choices: tuple) -> Any:
    if v not in choices:
        raise ConfigError(f"baseline {label!r}: {name} must be one of {choices}, got {v!r}")
    return v
