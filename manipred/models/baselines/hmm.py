"""GMM-HMM baseline: PCA-128 -> one ``hmmlearn.hmm.GMMHMM`` per class (the paper: "the mixture of Gaussian
assumption and ... the number of hidden states as five").

The class models are fitted in ``n_jobs`` worker processes, each seeded alone and with OpenMP at one thread, so
results depend on neither. ``GMMHMM`` uses ``min_covar`` only to initialise, so EM can let a variance fall to 0
and the model silently becomes NaN: each fit is checked (``_degenerate``) and redone with MAP priors, then with
one mixture component, else ``DegenerateFitError``.

Per frame: one forward pass gives L[t, c] = log p(x_1..t | c) for all classes; p_t is a softmax over the allowed
classes of L / temperature (``normalize="none"``, Bayes at temperature 1) or L / ((t + 1)·temperature)
(``"length"``, softer). Both keep the argmax, so the whole-sequence decision is the maximum likelihood.
"""
from __future__ import annotations

import logging
import logging.handlers
import re
import sys
import warnings
from typing import Literal

import joblib
import numpy as np
from hmmlearn.hmm import GMMHMM
from scipy.special import logsumexp
from threadpoolctl import threadpool_limits

from manipred.models.baselines.base import (DegenerateFitError, SequenceBaseline, canonicalize, check_choice,
                                            check_positive_int, estimator_from_state, estimator_state,
                                            restricted_softmax)
from manipred.core.errors import ConfigError
from manipred.core.registry import register

log = logging.getLogger("manipred.models.baselines")

_COV = ("diag", "spherical", "full", "tied")
_NORM = ("none", "length")


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = a.max(axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore", under="ignore"):
        return np.log(np.exp(a - m).sum(axis=axis)) + np.squeeze(m, axis=axis)


def forward_prefix_loglik(log_start: np.ndarray, log_trans: np.ndarray, log_b: np.ndarray) -> np.ndarray:
    """Prefix log-likelihoods T×K, [t, k] = log p(x_1..t | model k), of K HMMs in one forward pass: log_start
    K×S, log_trans K×S×S (row = from-state), log_b T×K×S emission log-densities."""
    T = log_b.shape[0]
    out = np.empty((T, log_b.shape[1]))
    alpha = log_start + log_b[0]  # K×S
    out[0] = _logsumexp(alpha, axis=1)
    for t in range(1, T):
        alpha = _logsumexp(alpha[:, :, None] + log_trans, axis=1) + log_b[t]
        out[t] = _logsumexp(alpha, axis=1)
    return out


_CHUNK_MB = 64


def emission_loglik(models: list[GMMHMM], Z: np.ndarray) -> np.ndarray:
    """T×K×S emission log-densities of K class models (-inf pads models with fewer states), the values of each
    model's ``_compute_log_likelihood(Z)``. Diagonal and spherical models of one shape are computed together, in
    chunks of frames, with hmmlearn's own elementwise arithmetic; full and tied covariances are left to hmmlearn."""
    T, F = Z.shape
    out = np.full((T, len(models), max(m.n_components for m in models)), -np.inf)
    groups: dict[tuple[int, int], list[int]] = {}
    for k, m in enumerate(models):
        if m.covariance_type in ("diag", "spherical"):
            groups.setdefault((m.n_components, m.n_mix), []).append(k)
        else:
            out[:, k, :m.n_components] = m._compute_log_likelihood(Z)
    for (S, M), ks in groups.items():
        means = np.stack([models[k].means_ for k in ks])  # G×S×M×F
        covs = np.stack([np.broadcast_to(models[k].covars_[..., None] if models[k].covariance_type == "spherical"
                                         else models[k].covars_, (S, M, F)) for k in ks])
        covs = np.maximum(covs, np.finfo(float).tiny)
        const = F * np.log(2 * np.pi) + np.log(covs).sum(axis=-1)  # G×S×M
        with np.errstate(divide="ignore"):
            log_w = np.log(np.stack([models[k].weights_ for k in ks]))
        rows = max(1, int(_CHUNK_MB * 2 ** 20 // (8 * means.size)))
        for a in range(0, T, rows):
            X = Z[a:a + rows, None, None, None, :]
            with np.errstate(over="ignore"):
                dens = -0.5 * (const + ((X - means) ** 2 / covs).sum(axis=-1)) + log_w  # t×G×S×M
            with np.errstate(under="ignore"):
                out[a:a + rows, ks, :S] = logsumexp(dens, axis=-1)
    return out


def _regularising_priors(covariance_type: str, min_covar: float, n_frames: int, n_mix: int, n_features: int) -> dict:
    """MAP priors of ``GMMHMM`` for features of unit average variance (the PCA step's scaling): kappa pseudo-frames
    of variance v0 at the origin per component, so that no variance falls below ``min_covar`` (identical frames
    give kappa*v0/(N + kappa) >= min_covar); Dirichlet pseudo-counts of 0.01 keep unvisited states defined."""
    v0 = max(1.0, 2.0 * min_covar)
    kappa = max(1.0, min_covar * n_frames / (v0 - min_covar))
    eye = kappa * v0 * np.eye(n_features)
    cov = {"diag": {"covars_prior": -1.5 + kappa / 2, "covars_weight": kappa * v0 / 2},
           "spherical": {"covars_prior": -(n_mix + 2) / 2 + kappa * n_features / 2,
                         "covars_weight": kappa * n_features * v0 / 2},
           "full": {"covars_prior": eye, "covars_weight": -(n_features + 2.0) + kappa},
           "tied": {"covars_prior": eye, "covars_weight": -(n_mix + n_features + 1.0) + kappa}}[covariance_type]
    return {"weights_prior": 1.01, "startprob_prior": 1.01, "transmat_prior": 1.01,
            "means_prior": 0.0, "means_weight": 1.0, **cov}


def _fit_recording(m: GMMHMM, X: np.ndarray, lengths: list[int]) -> dict:
    """``m.fit`` with library warnings and hmmlearn log lines captured, returned with EM's error for ``_degenerate``."""
    hmm_log, handler = logging.getLogger("hmmlearn"), logging.handlers.BufferingHandler(sys.maxsize)
    saved = hmm_log.level, hmm_log.propagate
    hmm_log.setLevel(logging.WARNING)
    handler.setLevel(logging.WARNING)
    hmm_log.propagate = False
    hmm_log.addHandler(handler)
    error = None
    try:
        with warnings.catch_warnings(record=True) as caught, threadpool_limits(limits=1, user_api="openmp"):
            warnings.simplefilter("always")
            try:
                m.fit(X, lengths=lengths)
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as e:  # EM hit NaN/singular states
                error = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    finally:
        hmm_log.removeHandler(handler)
        hmm_log.setLevel(saved[0])
        hmm_log.propagate = saved[1]
    numeric = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    return {"error": error, "numeric": numeric, "log": [r.getMessage() for r in handler.buffer]}


_DROP = re.compile(r"Current: (\S+) is not greater than (\S+)")


def _degenerate(m: GMMHMM, events: dict, min_covar: float, strict: bool) -> str:
    """Why the fitted ``m`` is unusable ('' if it is not); ``strict`` (plain maximum likelihood, which never
    decreases in exact arithmetic) also rejects a log-likelihood that fell by more than 0.1 % during EM."""
    numeric = f" (numpy: {events['numeric'][0]})" if events["numeric"] else ""
    if events["error"]:
        return f"EM failed: {events['error']}{numeric}"
    for name in ("startprob_", "transmat_", "weights_", "means_", "covars_"):
        if not np.isfinite(np.asarray(getattr(m, name), dtype=np.float64)).all():
            return f"NaN or inf in {name.rstrip('_')}{numeric}"
    v = np.asarray(m.covars_, dtype=np.float64)  # finite here
    v = np.linalg.eigvalsh(v).ravel() if m.covariance_type in ("full", "tied") else v.ravel()
    if v.min() < min_covar / 100:
        return f"a variance collapsed to {v.min():.2g} (floor {min_covar / 100:.2g}): frames of one value"
    history = [float(h) for h in m.monitor_.history]
    if not history or not np.isfinite(history).all():
        return "the log-likelihood is not finite"
    if strict:
        for msg in events["log"]:
            hit = _DROP.search(msg)
            if hit:
                cur, prev = float(hit.group(1)), float(hit.group(2))
                if not np.isfinite(cur) or prev - cur > 1e-3 * max(abs(prev), 1.0):
                    return f"the log-likelihood fell during EM ({prev:.6g} -> {cur:.6g})"
    return ""


@register("baseline", "hmm")
class HMMBaseline(SequenceBaseline):
    """One 5-state GMM-HMM per class on PCA-128 features; per-frame forward-algorithm class posterior."""

    name = "hmm"

    def __init__(self, n_states: int = 5, n_mix: int = 2,
                 covariance_type: Literal["diag", "spherical", "full", "tied"] = "diag", n_iter: int = 20,
                 tol: float = 1e-2, min_covar: float = 1e-3, normalize: Literal["none", "length"] = "none",
                 temperature: float = 1.0, pca_components: int = 128, pca_max_frames: int | None = 20000,
                 n_jobs: int = -1, random_state: int = 0):
        super().__init__(pca_components, pca_max_frames, random_state)
        lab = self.name
        self.n_states = check_positive_int(lab, "n_states", n_states)
        self.n_mix = check_positive_int(lab, "n_mix", n_mix)
        self.n_iter = check_positive_int(lab, "n_iter", n_iter)
        self.covariance_type = check_choice(lab, "covariance_type", covariance_type, _COV)
        self.normalize = check_choice(lab, "normalize", normalize, _NORM)
        if not float(temperature) > 0:
            raise ConfigError(f"baseline 'hmm': temperature must be > 0, got {temperature!r}")
        if not float(min_covar) > 0:
            raise ConfigError(f"baseline 'hmm': min_covar must be > 0, got {min_covar!r}")
        self.tol = float(tol)
        self.min_covar = float(min_covar)
        self.temperature = float(temperature)
        if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs == 0 or n_jobs < -1:
            raise ConfigError(f"baseline 'hmm': n_jobs must be a positive integer or -1 (every core), got {n_jobs!r}")
        self.n_jobs = n_jobs
        self.models_: dict[int, GMMHMM] = {}

    def _new_model(self, S: int, M: int, X: np.ndarray, regularise: bool = False) -> GMMHMM:
        """A class model of S states and M mixtures; ``regularise``: with the MAP priors for the frames X."""
        prior = _regularising_priors(self.covariance_type, self.min_covar, len(X), M, X.shape[1]) if regularise else {}
        return GMMHMM(n_components=S, n_mix=M, covariance_type=self.covariance_type, n_iter=self.n_iter,
                      tol=self.tol, min_covar=self.min_covar, random_state=self.random_state, **prior)

    def fit(self, sequences, targets, n_classes, allowed=None) -> "HMMBaseline":
        seqs, y, n_classes, pca = self._check_fit_inputs(sequences, targets, n_classes, allowed)
        Z = [pca.transform(s) for s in seqs]
        self.pca_, self.models_ = None, {}  # a refit ships no earlier fit to the worker processes
        classes = [int(c) for c in np.unique(y)]
        workers = min(len(classes), joblib.cpu_count() if self.n_jobs == -1 else self.n_jobs)
        fitted = joblib.Parallel(n_jobs=workers)(
            joblib.delayed(self._fit_class)([Z[i] for i in np.flatnonzero(y == c)], c) for c in classes)
        models = {c: model for c, (model, _) in zip(classes, fitted)}
        notes = [f"class {c}: {note}" for c, (_, note) in zip(classes, fitted) if note]
        if notes:
            more = f"; and {len(notes) - 3} more" if len(notes) > 3 else ""
            log.warning(f"hmm: {len(notes)} of {len(models)} class models adapted to the data: "
                        f"{'; '.join(notes[:3])}{more}")
        self.pca_, self.models_ = pca, models
        self.n_classes_ = n_classes
        self.feature_dim_ = seqs[0].shape[1]
        return self

    def _fit_class(self, Zc: list[np.ndarray], c: int) -> tuple[GMMHMM, str]:
        """Class c's GMM-HMM and a notice of what was adapted ('' if the plain fit was healthy)."""
        X, lengths = np.concatenate(Zc), [len(z) for z in Zc]
        distinct = len(np.unique(X, axis=0))
        S = min(self.n_states, distinct)
        M = max(1, min(self.n_mix, distinct // S))
        notes = [f"{S} states, {M} mixture component(s) (only {distinct} distinct frames)"] if (S, M) != (
            self.n_states, self.n_mix) else []
        tries = [(S, M, False), (S, M, True), (S, 1, True)]
        reason = first = ""
        for S_, M_, reg in dict.fromkeys(tries):
            m = self._new_model(S_, M_, X, reg)
            events = _fit_recording(m, X, lengths)
            reason = _degenerate(m, events, self.min_covar, strict=not reg)
            if not reason:
                if reg:
                    notes.append(f"regularised (priors{', 1 mixture' if M_ == 1 < M else ''}) after {first}")
                return canonicalize(m), ", ".join(notes)
            first = reason if not reg else first
        raise DegenerateFitError(self.name, f"{reason}, also with priors and 1 mixture component; "
                                            f"{len(Zc)} sequences, {len(X)} frames, {distinct} distinct", c)

    def features(self, seq: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return self.pca_.transform(self._as_seq(seq))

    def prefix_loglik(self, seq: np.ndarray) -> np.ndarray:
        """T×C: [t, c] = log p(x_1..t | class c) (-inf for classes without a model), one forward pass."""
        Z = self.features(seq)
        T = len(Z)
        out = np.full((T, self.n_classes_), -np.inf)
        if not self.models_:
            return out
        cls = sorted(self.models_)
        ms = [self.models_[c] for c in cls]
        # class models may have fewer states (see _fit_class): pad to the largest with unreachable states
        S = max(m.n_components for m in ms)
        log_start = np.full((len(ms), S), -np.inf)
        log_trans = np.full((len(ms), S, S), -np.inf)
        with np.errstate(divide="ignore"):
            for k, m in enumerate(ms):
                n = m.n_components
                log_start[k, :n] = np.log(m.startprob_)
                log_trans[k, :n, :n] = np.log(m.transmat_)
        out[:, cls] = forward_prefix_loglik(log_start, log_trans, emission_loglik(ms, Z))
        return out

    def predict_frames(self, seq, allowed=None) -> np.ndarray:
        self._check_fitted()
        mask = self._as_mask(allowed, self.n_classes_)
        L = self.prefix_loglik(seq)
        div = self.temperature
        if self.normalize == "length":
            div = div * np.arange(1, len(L) + 1, dtype=np.float64)[:, None]
        return restricted_softmax(L / div, mask)

    def _fitted_state(self) -> dict:
        return {"models": {str(c): estimator_state(m, skip=("monitor_",)) for c, m in self.models_.items()}}

    def _load_fitted(self, d: dict) -> None:
        self.models_ = {int(c): estimator_from_state(GMMHMM, s) for c, s in d["models"].items()}
