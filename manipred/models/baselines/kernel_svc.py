"""``sklearn.svm.SVC`` fitted and evaluated on kernel matrices that BLAS computes, rather than libsvm's one pair at
a time: ``fit`` solves the same dual problem on the precomputed Gram matrix (up to ``gram_max_mb``) and returns an
ordinary SVC of the configured kernel; ``decision_function`` agrees with libsvm's to rounding.
"""
from __future__ import annotations

import numpy as np
from sklearn.base import clone
from sklearn.metrics.pairwise import pairwise_kernels
from sklearn.svm import SVC
from sklearn.utils.multiclass import _ovr_decision_function

KERNELS = ("linear", "poly", "rbf", "sigmoid")
_CHUNK_MB = 256


def _gamma(svc: SVC, X: np.ndarray) -> float:
    """The ``_gamma`` libsvm's fit of ``svc`` on dense X uses (scikit-learn's rule for 'scale' and 'auto')."""
    if svc.gamma == "scale":
        var = X.var()
        return 1.0 / (X.shape[1] * var) if var != 0 else 1.0
    if svc.gamma == "auto":
        return 1.0 / X.shape[1]
    return float(svc.gamma)


def kernel(svc: SVC, X: np.ndarray, Y: np.ndarray, gamma: float | None = None) -> np.ndarray:
    """len(X)×len(Y) kernel matrix of ``svc``'s kernel (fitted ``_gamma`` unless ``gamma`` is given)."""
    return pairwise_kernels(X, Y, metric=svc.kernel, filter_params=True, gamma=svc._gamma if gamma is None else gamma,
                            degree=svc.degree, coef0=svc.coef0)


def fit(svc: SVC, X: np.ndarray, y: np.ndarray, gram_max_mb: float) -> SVC:
    """``svc.fit(X, y)``, on the precomputed Gram matrix when it takes at most ``gram_max_mb`` MB."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    if svc.kernel not in KERNELS or len(X) ** 2 * 8 > gram_max_mb * 2 ** 20:
        return svc.fit(X, y)
    gamma = _gamma(svc, X)
    on_gram = clone(svc).set_params(kernel="precomputed").fit(kernel(svc, X, X, gamma), y)
    params = svc.get_params(deep=False)
    for k, v in vars(on_gram).items():
        if k not in params:
            setattr(svc, k, v)
    svc.support_vectors_ = X[on_gram.support_]
    svc._gamma, svc.shape_fit_, svc.n_features_in_ = gamma, X.shape, X.shape[1]
    return svc


def decision_function(svc: SVC, X: np.ndarray) -> np.ndarray:
    """``svc.decision_function(X)`` (dense X, fitted C-SVC of a kernel in ``KERNELS``) through BLAS."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    sv, coef = svc.support_vectors_, svc.dual_coef_
    C = len(svc.classes_)
    bounds = np.concatenate([[0], np.cumsum(svc.n_support_)])
    first, second = np.triu_indices(C, 1)  # libsvm's pair order: (0,1), (0,2), ..., (1,2), ...
    # class c's block of C-1 columns: its support vectors' kernel sums with coefficient row r (pair partner)
    col_first = first * (C - 1) + second - 1  # pair (i, j): class i's coefficients sit in row j-1 ...
    col_second = second * (C - 1) + first  # ... and class j's in row i
    rows = max(1, int(_CHUNK_MB * 2 ** 20 // (8 * max(len(sv), 1))))
    out = np.empty((len(X), len(first)))
    for s in range(0, len(X), rows):
        K = kernel(svc, X[s:s + rows], sv)
        A = np.concatenate([K[:, a:b] @ coef[:, a:b].T for a, b in zip(bounds[:-1], bounds[1:])], axis=1)
        out[s:s + rows] = A[:, col_first] + A[:, col_second] + svc.intercept_
    if C == 2:
        return out.ravel()
    if svc.decision_function_shape == "ovr":
        return _ovr_decision_function(out < 0, -out, C)
    return out
