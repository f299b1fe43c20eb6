"""The SVC fitted on a BLAS-computed Gram matrix and evaluated through BLAS is libsvm's own model and output."""
import numpy as np
import pytest
from sklearn.svm import SVC

from manipred.models.baselines import SVMBaseline, kernel_svc


def _data(n_classes: int, n: int = 240, d: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, n_classes, n)
    X = rng.standard_normal((n, d))
    X[:, 0] += y  # separable enough for a few hundred support vectors, not all of them
    return X, y, rng.standard_normal((70, d))


@pytest.mark.parametrize("n_classes", [2, 3, 5])
@pytest.mark.parametrize("kern", ["rbf", "linear", "poly", "sigmoid"])
def test_fit_on_the_gram_matrix_is_libsvms_own_fit(n_classes, kern):
    X, y, _ = _data(n_classes)
    ref = SVC(kernel=kern, break_ties=True, random_state=0).fit(X, y)
    got = kernel_svc.fit(SVC(kernel=kern, break_ties=True, random_state=0), X, y, gram_max_mb=10)
    assert got.kernel == kern and got.support_vectors_.shape == ref.support_vectors_.shape
    np.testing.assert_array_equal(got.support_, ref.support_)
    np.testing.assert_array_equal(got.n_support_, ref.n_support_)
    np.testing.assert_array_equal(got.support_vectors_, ref.support_vectors_)
    assert got._gamma == ref._gamma
    # the same dual problem on the same kernel values: identical for rbf, equal to rounding for the others
    tol = 0 if kern == "rbf" else 1e-12
    np.testing.assert_allclose(got.dual_coef_, ref.dual_coef_, rtol=0, atol=tol)
    np.testing.assert_allclose(got.intercept_, ref.intercept_, rtol=0, atol=tol)


@pytest.mark.parametrize("n_classes", [2, 4])
@pytest.mark.parametrize("shape", ["ovr", "ovo"])
@pytest.mark.parametrize("kern", ["rbf", "poly"])
def test_decision_function_is_libsvms_in_any_chunking(monkeypatch, n_classes, shape, kern):
    X, y, F = _data(n_classes, seed=1)
    svc = SVC(kernel=kern, decision_function_shape=shape, random_state=0).fit(X, y)
    want = svc.decision_function(F)
    got = kernel_svc.decision_function(svc, F)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
    monkeypatch.setattr(kernel_svc, "_CHUNK_MB", 1e-4)  # a handful of rows per chunk
    np.testing.assert_allclose(kernel_svc.decision_function(svc, F), want, rtol=0, atol=1e-10)
    # the object fitted on the Gram matrix answers libsvm's own decision_function the same way
    on_gram = kernel_svc.fit(SVC(kernel=kern, decision_function_shape=shape, random_state=0), X, y, gram_max_mb=10)
    np.testing.assert_allclose(on_gram.decision_function(F), want, rtol=0, atol=1e-10)


def test_a_gram_matrix_over_the_cap_fits_through_libsvms_kernel(monkeypatch):
    X, y, _ = _data(3)
    calls = []
    real = kernel_svc.kernel
    monkeypatch.setattr(kernel_svc, "kernel", lambda *a, **k: calls.append(a[1].shape) or real(*a, **k))
    need_mb = len(X) ** 2 * 8 / 2 ** 20
    kernel_svc.fit(SVC(), X, y, gram_max_mb=need_mb * 0.99)
    assert calls == []
    kernel_svc.fit(SVC(), X, y, gram_max_mb=need_mb)
    assert calls == [X.shape]


def test_svm_baseline_outputs_do_not_depend_on_the_kernel_path():
    rng = np.random.default_rng(3)
    seqs = [rng.standard_normal((int(rng.integers(20, 50)), 12)) + (i % 3) for i in range(24)]
    ys = [i % 3 for i in range(24)]
    fast = SVMBaseline(window=8, pca_components=6).fit(seqs, ys, 3)
    slow = SVMBaseline(window=8, pca_components=6, gram_max_mb=0).fit(seqs, ys, 3)
    np.testing.assert_array_equal(fast.svc_.dual_coef_, slow.svc_.dual_coef_)
    for s in seqs[:5]:
        np.testing.assert_allclose(fast.predict_frames(s), slow.predict_frames(s), rtol=0, atol=1e-12)
