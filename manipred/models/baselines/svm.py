"""SVM baseline: PCA-128 -> sliding-window features -> ``sklearn.svm.SVC``, combined by majority voting (the
paper: "we used a sliding window (size=36) mechanism ... and then combined the results using majority voting").

A window ending at frame e covers frames e-W+1..e, frame 0 repeated before the start, described by
per-component mean and std (``meanstd``) or ``concat_frames`` evenly picked frames (``concat``), standardised.
The SVC (``break_ties=True``, ovr) is fitted and evaluated through BLAS (``kernel_svc``). ``calibrate=True``
(``SVC(probability=True)`` is deprecated) keeps the final SVC and sigmoids of
``CalibratedClassifierCV(method="sigmoid", ensemble=False)``, folds split by sequence. Training windows end at
T-1, T-1-stride, ...; ``partial_windows`` keeps the early ones asked about online.

At frame t the window set is the partial window ending at t (t < W-1), else the full windows ending at W-1..t.
Each votes for its allowed ovr argmax (``SVC.predict``) with probabilities m (softmax of the allowed decision
values, or the calibrated ones). ``majority`` (the paper's): p_t = (votes + mean m) / (n + 1), the majority
vote with ties broken by the mean probability; ``soft``: p_t = mean m. Classes not allowed or not trained get 0.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from manipred.models.baselines import kernel_svc
from manipred.models.baselines.base import (DegenerateFitError, SequenceBaseline, canonicalize, check_choice,
                                            check_positive_int, estimator_from_state, estimator_state,
                                            restricted_softmax)
from manipred.core.errors import ConfigError
from manipred.core.registry import register

_FEATURES = ("meanstd", "concat")
_VOTING = ("majority", "soft")


@register("baseline", "svm")
class SVMBaseline(SequenceBaseline):
    """SVM on PCA-128 sliding-window (size 36) features, per-frame majority vote over past windows."""

    name = "svm"

    def __init__(self, window: int = 36, stride: int = 4, window_feature: Literal["meanstd", "concat"] = "meanstd",
                 concat_frames: int = 6, kernel: Literal["linear", "poly", "rbf", "sigmoid"] = "rbf", C: float = 1.0,
                 gamma: Literal["scale", "auto"] | float = "scale", calibrate: bool = False,
                 voting: Literal["majority", "soft"] = "majority", partial_windows: bool = True,
                 pca_components: int = 128, pca_max_frames: int | None = 20000, cache_size: float = 500.0,
                 gram_max_mb: float = 4096.0, random_state: int = 0):
        super().__init__(pca_components, pca_max_frames, random_state)
        lab = self.name
        self.window = check_positive_int(lab, "window", window)
        self.stride = check_positive_int(lab, "stride", stride)
        self.concat_frames = check_positive_int(lab, "concat_frames", concat_frames)
        self.window_feature = check_choice(lab, "window_feature", window_feature, _FEATURES)
        self.voting = check_choice(lab, "voting", voting, _VOTING)
        self.kernel = check_choice(lab, "kernel", kernel, kernel_svc.KERNELS)
        if not float(C) > 0:
            raise ConfigError(f"baseline 'svm': C must be > 0, got {C!r}")
        if (isinstance(gamma, str) and gamma not in ("scale", "auto")) or (
                not isinstance(gamma, str) and not float(gamma) > 0):
            raise ConfigError(f"baseline 'svm': gamma must be 'scale', 'auto' or a positive float, got {gamma!r}")
        self.C = float(C)
        self.gamma = gamma if isinstance(gamma, str) else float(gamma)
        self.calibrate = bool(calibrate)
        self.partial_windows = bool(partial_windows)
        self.cache_size = float(cache_size)
        if not float(gram_max_mb) >= 0:
            raise ConfigError(f"baseline 'svm': gram_max_mb must be >= 0, got {gram_max_mb!r}")
        self.gram_max_mb = float(gram_max_mb)
        self.scaler_: StandardScaler | None = None
        self.svc_: SVC | None = None
        self.sigmoid_a_: np.ndarray | None = None  # calibrate=True: per decision column
        self.sigmoid_b_: np.ndarray | None = None
        self.calibrated_ = None  # calibrate=True: the fitted CalibratedClassifierCV (not in the state)

    def window_features_from_pca(self, Z: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Unscaled features of the windows ending at ``ends``, from PCA features Z."""
        idx = np.maximum(np.asarray(ends, dtype=np.int64)[:, None] + np.arange(-self.window + 1, 1)[None, :], 0)
        if self.window_feature == "meanstd":
            G = Z[idx]  # n×W×k
            return np.concatenate([G.mean(axis=1), G.std(axis=1)], axis=1)
        pos = np.round(np.linspace(0, self.window - 1, self.concat_frames)).astype(np.int64)
        G = Z[idx[:, pos]]  # n×frames×k
        return G.reshape(len(idx), -1)

    def window_features(self, seq: np.ndarray) -> np.ndarray:
        """What the SVC sees of the windows ending at every frame."""
        self._check_fitted()
        seq = self._as_seq(seq)
        return self.scaler_.transform(self.window_features_from_pca(self.pca_.transform(seq), np.arange(len(seq))))

    def training_ends(self, T: int) -> np.ndarray:
        ends = np.arange(T - 1, -1, -self.stride)[::-1]
        if not self.partial_windows:
            full = ends[ends >= self.window - 1]
            ends = full if len(full) else np.array([T - 1])
        return ends

    def fit(self, sequences, targets, n_classes, allowed=None) -> "SVMBaseline":
        seqs, y, n_classes, pca = self._check_fit_inputs(sequences, targets, n_classes, allowed)
        feats, labels = [], []
        for s, c in zip(seqs, y):
            ends = self.training_ends(len(s))
            feats.append(self.window_features_from_pca(pca.transform(s), ends))
            labels.append(np.full(len(ends), c))
        X = np.concatenate(feats)
        Y = np.concatenate(labels)
        groups = np.concatenate([np.full(len(f), i) for i, f in enumerate(feats)])
        scaler = StandardScaler().fit(X)
        svc = SVC(kernel=self.kernel, C=self.C, gamma=self.gamma, break_ties=True,
                  decision_function_shape="ovr", cache_size=self.cache_size, random_state=self.random_state)
        Xs = scaler.transform(X)
        self.sigmoid_a_ = self.sigmoid_b_ = self.calibrated_ = None
        if self.calibrate:
            svc, self.sigmoid_a_, self.sigmoid_b_ = self._fit_calibrated(svc, Xs, Y, groups, y)
        else:
            svc = kernel_svc.fit(svc, Xs, Y, self.gram_max_mb)
        if not all(np.isfinite(a).all() for a in (svc.dual_coef_, svc.intercept_, scaler.mean_, scaler.scale_)):
            raise DegenerateFitError(self.name, "the SVC or its window scaling has NaN or inf coefficients")
        self.pca_, self.scaler_, self.svc_ = pca, canonicalize(scaler), canonicalize(svc)
        self.n_classes_ = n_classes
        self.feature_dim_ = seqs[0].shape[1]
        self.n_train_windows_ = int(len(Y))
        return self

    def _fit_calibrated(self, svc, Xs, Y, groups, seq_y):
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.model_selection import StratifiedGroupKFold
        n_splits = min(3, int(np.bincount(seq_y).astype(float)[np.unique(seq_y)].min()))
        if n_splits < 2:
            raise ValueError("svm: calibrate=True needs at least 2 training sequences of every class")
        cv = list(StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state)
                  .split(Xs, Y, groups))
        cal = CalibratedClassifierCV(svc, method="sigmoid", cv=cv, ensemble=False).fit(Xs, Y)
        self.calibrated_ = cal  # for inspection only; not part of the state
        cc = cal.calibrated_classifiers_[0]
        a = np.array([float(c.a_) for c in cc.calibrators])
        b = np.array([float(c.b_) for c in cc.calibrators])
        return cc.estimator, a, b

    def _calibrated_proba(self, F: np.ndarray) -> np.ndarray:
        """CalibratedClassifierCV.predict_proba (sigmoid) from the kept SVC and sigmoids; n×len(classes_)."""
        d = kernel_svc.decision_function(self.svc_, F).reshape(len(F), -1)
        with np.errstate(over="ignore"):
            q = 1.0 / (1.0 + np.exp(self.sigmoid_a_[None, :] * d + self.sigmoid_b_[None, :]))
        if len(self.svc_.classes_) == 2:
            return np.concatenate([1.0 - q, q], axis=1)
        s = q.sum(axis=1, keepdims=True)
        return np.divide(q, s, out=np.full_like(q, 1.0 / q.shape[1]), where=s != 0)

    def window_outputs(self, F: np.ndarray, allowed: np.ndarray | None = None):
        """Per-window (vote class index, probability n×C over allowed) for standardised features F."""
        mask = self._as_mask(allowed, self.n_classes_)
        d = kernel_svc.decision_function(self.svc_, F)
        if d.ndim == 1:  # binary: decision > 0 means classes_[1]
            d = np.stack([-d, d], axis=1)
        dec = np.full((len(F), self.n_classes_), -np.inf)  # ovr decision values; -inf: classes never trained
        dec[:, self.svc_.classes_] = d
        votes = np.where(mask[None, :], dec, -np.inf).argmax(axis=1)
        if self.calibrate:
            P = np.zeros((len(F), self.n_classes_))
            P[:, self.svc_.classes_] = self._calibrated_proba(F)
            P[:, ~mask] = 0.0
            s = P.sum(axis=1, keepdims=True)
            dead = s[:, 0] <= 0
            P[dead] = mask
            P /= np.where(dead[:, None], mask.sum(), s)
        else:
            P = restricted_softmax(dec, mask)
        return votes, P

    def predict_frames(self, seq, allowed=None) -> np.ndarray:
        self._check_fitted()
        seq = self._as_seq(seq)
        mask = self._as_mask(allowed, self.n_classes_)
        T, W, C = len(seq), self.window, self.n_classes_
        trained = np.zeros(C, bool)
        trained[self.svc_.classes_] = True
        if not (mask & trained).any():
            return np.tile(mask / mask.sum(), (T, 1))
        votes, P = self.window_outputs(self.window_features(seq), mask)
        V = np.zeros((T, C))
        V[np.arange(T), votes] = 1.0
        n = np.ones(T)
        k = W - 1  # first frame with a full window
        if T > k:  # t >= W-1: cumulate over the full windows ending at W-1..t
            V[k:] = np.cumsum(V[k:], axis=0)
            P[k:] = np.cumsum(P[k:], axis=0)
            n[k:] = np.arange(1, T - k + 1)
        if self.voting == "majority":
            return (V + P / n[:, None]) / (n[:, None] + 1.0)
        return P / n[:, None]

    def _fitted_state(self) -> dict:
        return {"n_train_windows": self.n_train_windows_, "scaler": estimator_state(self.scaler_),
                "svc": estimator_state(self.svc_), "sigmoid_a": self.sigmoid_a_, "sigmoid_b": self.sigmoid_b_}

    def _load_fitted(self, d: dict) -> None:
        self.scaler_ = estimator_from_state(StandardScaler, d["scaler"])
        self.svc_ = estimator_from_state(SVC, d["svc"])
        self.sigmoid_a_, self.sigmoid_b_ = d["sigmoid_a"], d["sigmoid_b"]
        self.n_train_windows_ = int(d["n_train_windows"])
