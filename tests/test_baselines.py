"""SVM and GMM-HMM baselines: accuracy on synthetic sequences, equivalence with scikit-learn/hmmlearn,
train-only fitting, causality, ``allowed``, state round-trip, determinism."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.special import softmax

from manipred.models.baselines import HMMBaseline, PCAStep, SVMBaseline
from manipred.models.baselines.base import _is_plain
from manipred.core.errors import ConfigError

C, D = 5, 200
SVM_KW = dict(window=12, stride=3, pca_components=24)
HMM_KW = dict(n_mix=1, n_iter=8, pca_components=16)


def make_data(n_per_class: int, seed: int, noise: float = 6.0, lat: int = 8):
    """Class-dependent piecewise-linear latent trajectories (shared by all splits), projected to D + noise."""
    rng = np.random.default_rng(1234)  # class structure: same for every split
    P = rng.normal(size=(lat, D)) / np.sqrt(lat)
    keys = rng.normal(size=(C, 4, lat))
    rng = np.random.default_rng(seed)
    seqs, ys = [], []
    for c in range(C):
        for _ in range(n_per_class):
            T = int(rng.integers(40, 81))
            u = np.linspace(0, 3, T)
            i = np.minimum(u.astype(int), 2)
            f = (u - i)[:, None]
            traj = keys[c, i] * (1 - f) + keys[c, i + 1] * f + 0.3 * rng.normal(size=(T, lat))
            seqs.append(traj @ P + noise * rng.normal(size=(T, D)))
            ys.append(c)
    return seqs, np.array(ys)


@pytest.fixture(scope="module")
def data():
    tr, ytr = make_data(6, seed=1)
    te, yte = make_data(4, seed=2)
    return tr, ytr, te, yte


@pytest.fixture(scope="module")
def svm(data):
    tr, ytr, _, _ = data
    return SVMBaseline(**SVM_KW).fit(tr, ytr, C)


@pytest.fixture(scope="module")
def hmm(data):
    tr, ytr, _, _ = data
    return HMMBaseline(**HMM_KW).fit(tr, ytr, C)


def _acc(model, seqs, ys):
    return float(np.mean([model.predict_sequence(s).argmax() == c for s, c in zip(seqs, ys)]))


# ------------------------------------------------------------------ accuracy
@pytest.mark.parametrize("which", ["svm", "hmm"])
def test_beats_chance_on_held_out(which, svm, hmm, data):
    _, _, te, yte = data
    model = {"svm": svm, "hmm": hmm}[which]
    assert _acc(model, te, yte) > 0.6  # chance 0.2


# ------------------------------------------------------------------ equivalence with the libraries
def _manual_window_features(model: SVMBaseline, seq):
    """Independent re-derivation: sklearn PCA transform / global scale, edge-padded windows, mean/std."""
    Z = model.pca_.pca_.transform(seq) / model.pca_.scale_
    W = model.window
    padded = np.concatenate([np.repeat(Z[:1], W - 1, axis=0), Z])
    rows = []
    for e in range(len(Z)):
        w = padded[e:e + W]  # frames e-W+1..e of the original, frame 0 repeated before the start
        rows.append(np.concatenate([w.mean(0), w.std(0)]))
    return model.scaler_.transform(np.array(rows))


def test_svm_equals_sklearn(svm, data):
    _, _, te, _ = data
    seq = te[0]
    F = _manual_window_features(svm, seq)
    np.testing.assert_allclose(svm.window_features(seq), F, rtol=1e-10, atol=1e-10)
    votes, _ = svm.window_outputs(F)
    np.testing.assert_array_equal(votes, svm.svc_.predict(F))  # each window's vote is SVC.predict
    # the documented vote -> probability rule, rebuilt from SVC.predict and SVC.decision_function
    pred, dec = svm.svc_.predict(F), svm.svc_.decision_function(F)
    m = softmax(dec, axis=1)
    out = svm.predict_frames(seq)
    W = svm.window
    for t in (0, 5, W - 2, W - 1, W + 3, len(seq) - 1):
        sel = [t] if t < W - 1 else list(range(W - 1, t + 1))
        v = np.bincount(pred[sel], minlength=C)
        want = (v + m[sel].mean(0)) / (len(sel) + 1)
        np.testing.assert_allclose(out[t], want, rtol=1e-10, atol=1e-12)
    # whole-sequence decision = majority vote of SVC.predict over all full windows
    counts = np.bincount(pred[W - 1:], minlength=C)
    if (counts == counts.max()).sum() == 1:
        assert svm.predict_sequence(seq).argmax() == counts.argmax()


def test_svm_calibrated_equals_sklearn(data):
    tr, ytr, te, yte = data
    model = SVMBaseline(**SVM_KW, calibrate=True).fit(tr, ytr, C)
    F = model.window_features(te[3])
    np.testing.assert_allclose(model._calibrated_proba(F), model.calibrated_.predict_proba(F), atol=1e-12)
    np.testing.assert_array_equal(model.window_outputs(F)[0], model.calibrated_.calibrated_classifiers_[0]
                                  .estimator.predict(F))
    out = model.predict_frames(te[3])
    np.testing.assert_allclose(out.sum(1), 1.0)
    assert _acc(model, te, yte) > 0.6


def test_hmm_equals_hmmlearn(hmm, data):
    _, _, te, _ = data
    for seq in te[:3]:
        Z = hmm.pca_.pca_.transform(seq) / hmm.pca_.scale_
        np.testing.assert_allclose(hmm.features(seq), Z, rtol=1e-12)
        L = hmm.prefix_loglik(seq)
        for t in (0, 1, 17, len(seq) - 1):  # forward pass prefix = GMMHMM.score of the prefix
            want = [hmm.models_[c].score(Z[:t + 1]) for c in range(C)]
            np.testing.assert_allclose(L[t], want, rtol=1e-9)
        scores = np.array([hmm.models_[c].score(Z) for c in range(C)])
        assert hmm.predict_sequence(seq).argmax() == scores.argmax()
        np.testing.assert_allclose(hmm.predict_sequence(seq), softmax(scores), atol=1e-12)


def test_hmm_class_models_do_not_depend_on_the_worker_processes(hmm, data):
    """The class models are fitted side by side in worker processes (n_jobs); each is seeded alone, so one
    process gives the same models, bit for bit."""
    tr, ytr, te, _ = data
    assert hmm.n_jobs == -1  # the fixture used the default: workers
    alone = HMMBaseline(**HMM_KW, n_jobs=1).fit(tr, ytr, C)
    two = HMMBaseline(**HMM_KW, n_jobs=2).fit(tr, ytr, C)
    for other in (alone, two):
        np.testing.assert_equal(other.state_dict()["models"], hmm.state_dict()["models"])  # exact, nested
        np.testing.assert_array_equal(other.predict_frames(te[0]), hmm.predict_frames(te[0]))


def test_degenerate_fit_error_crosses_from_a_worker_process_intact():
    from manipred.models.baselines.base import DegenerateFitError
    e = DegenerateFitError("hmm", "a variance collapsed", 2, ["a", "b", "c"])
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is DegenerateFitError and str(back) == str(e) and back.class_index == 2


def test_hmm_length_normalisation_keeps_argmax(hmm, data):
    _, _, te, _ = data
    soft = HMMBaseline(**{**HMM_KW, "normalize": "length"})
    soft.load_state_dict({**hmm.state_dict(), "params": {**hmm.get_params(), "normalize": "length"}})
    plain, normed = hmm.predict_frames(te[1]), soft.predict_frames(te[1])
    np.testing.assert_array_equal(plain.argmax(1), normed.argmax(1))
    assert normed.max(1).mean() < plain.max(1).mean()  # softer


# ------------------------------------------------------------------ no test data in the fit
@pytest.mark.parametrize("which", ["svm", "hmm"])
def test_fit_sees_training_frames_only_and_is_deterministic(which, svm, hmm, data, monkeypatch):
    tr, ytr, te, _ = data
    reference = {"svm": svm, "hmm": hmm}[which]  # fitted on training data only (other tests predicted with it)
    cls, kw = type(reference), reference.get_params()
    seen = []
    real_fit = PCAStep.fit

    def spy(self, sequences, *args):
        seen.extend(np.asarray(s) for s in sequences)
        return real_fit(self, sequences, *args)

    monkeypatch.setattr(PCAStep, "fit", spy)
    model = cls(**kw).fit(tr, ytr, C)
    train_rows = {r.tobytes() for s in tr for r in s}
    test_rows = {r.tobytes() for s in te for r in s}
    seen_rows = {r.tobytes() for s in seen for r in s}
    assert seen_rows == train_rows and not (seen_rows & test_rows)
    # predicting on (wildly perturbed) test data leaves the fitted state untouched, and the state is
    # identical to the fixture's, an independent fit (determinism) that never had test data around
    before = pickle.dumps(model.state_dict())
    for s in te:
        model.predict_frames(s * 1e3 + 7.0)
    assert pickle.dumps(model.state_dict()) == before
    assert pickle.dumps(reference.state_dict()) == before
    np.testing.assert_array_equal(model.predict_frames(te[2]), reference.predict_frames(te[2]))


def test_pca_subsample_and_clip_rule():
    rng = np.random.default_rng(0)
    seqs = [rng.normal(size=(10, 50)) for _ in range(3)]  # 30 frames, D=50
    step = PCAStep(n_components=128).fit(seqs)
    assert step.n_components_ == 30  # min(128, 30 frames, 50 dims)
    step = PCAStep(n_components=128, max_frames=12, random_state=3).fit(seqs)
    assert step.n_fit_frames_ == 12 and step.n_components_ == 12
    step = PCAStep(n_components=8).fit(seqs)
    Z = np.concatenate([step.transform(s) for s in seqs])
    np.testing.assert_allclose(Z.var(0, ddof=1).mean(), 1.0, rtol=1e-6)  # global rescale


# ------------------------------------------------------------------ causality, allowed, short sequences
@pytest.mark.parametrize("which", ["svm", "hmm"])
def test_causal(which, svm, hmm, data):
    model = {"svm": svm, "hmm": hmm}[which]
    seq = data[2][5]
    out = model.predict_frames(seq)
    assert out.shape == (len(seq), C)
    np.testing.assert_allclose(out.sum(1), 1.0)
    for t in (0, 7, 30):
        bent = seq.copy()
        bent[t + 1:] = np.random.default_rng(t).normal(size=bent[t + 1:].shape) * 50
        np.testing.assert_array_equal(model.predict_frames(bent)[:t + 1], out[:t + 1])
        # the prefix alone gives the same rows (up to BLAS blocking differences in the PCA matmul)
        np.testing.assert_allclose(model.predict_frames(seq[:t + 1]), out[:t + 1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("which", ["svm", "hmm"])
def test_allowed_restricts(which, svm, hmm, data):
    model = {"svm": svm, "hmm": hmm}[which]
    _, _, te, yte = data
    allowed = np.zeros(C, bool)
    allowed[[1, 3]] = True
    for seq in te[:4]:  # class 0 sequences: the right answer is not allowed
        out = model.predict_frames(seq, allowed)
        assert np.all(out[:, ~allowed] == 0)
        np.testing.assert_allclose(out.sum(1), 1.0)
        assert set(out.argmax(1)) <= {1, 3}
    with pytest.raises(ValueError):
        model.predict_frames(te[0], np.zeros(C, bool))


def test_fit_allowed_is_validated(data):
    tr, ytr, _, _ = data
    masks = [np.eye(C, dtype=bool)[(c + 1) % C] for c in ytr]  # target never allowed
    with pytest.raises(ValueError, match="outside its allowed"):
        SVMBaseline(**SVM_KW).fit(tr, ytr, C, allowed=masks)


def test_sequences_shorter_than_window(svm, hmm, data):
    seq = data[2][0][:5]
    for model in (svm, hmm):
        out = model.predict_frames(seq)
        assert out.shape == (5, C) and np.allclose(out.sum(1), 1.0)


def test_untrained_class_gets_zero(data):
    tr, ytr, te, _ = data
    keep = ytr != 4
    model = SVMBaseline(**SVM_KW).fit([s for s, k in zip(tr, keep) if k], ytr[keep], C)
    assert np.all(model.predict_frames(te[0])[:, 4] == 0)
    only4 = np.eye(C, dtype=bool)[4]
    np.testing.assert_array_equal(model.predict_frames(te[0], only4)[:, 4], 1.0)


# ------------------------------------------------------------------ state, determinism, config
@pytest.mark.parametrize("which", ["svm", "hmm"])
def test_state_dict_round_trip(which, svm, hmm, data):
    model = {"svm": svm, "hmm": hmm}[which]
    state = model.state_dict()
    assert _is_plain(state)
    fresh = type(model)()  # default params: load_state_dict restores the fitted ones
    fresh.load_state_dict(pickle.loads(pickle.dumps(state)))
    assert fresh.get_params() == model.get_params()
    for seq in data[2][:3]:
        np.testing.assert_array_equal(fresh.predict_frames(seq), model.predict_frames(seq))


def test_config_errors_and_registry():
    with pytest.raises(ConfigError):
        SVMBaseline(kernel="nope")
    with pytest.raises(ConfigError):
        SVMBaseline(window=0)
    with pytest.raises(ConfigError):
        HMMBaseline(normalize="softmax")
    with pytest.raises(ConfigError, match="n_jobs"):
        HMMBaseline(n_jobs=0)
    with pytest.raises(ConfigError, match="gram_max_mb"):
        SVMBaseline(gram_max_mb=-1)
    from manipred.core import registry
    assert registry._REGISTRY["baseline"]["svm"].factory is SVMBaseline
    assert registry._REGISTRY["baseline"]["hmm"].factory is HMMBaseline
    registry.check_kwargs("baseline", "svm", SVMBaseline, {"window": 36, "C": 2.0})
    with pytest.raises(ConfigError, match="did you mean"):
        registry.check_kwargs("baseline", "hmm", HMMBaseline, {"n_state": 5})
    with pytest.raises(RuntimeError, match="not fitted"):
        HMMBaseline().predict_frames(np.zeros((3, 4)))


@pytest.mark.parametrize("cov", ["diag", "spherical", "full"])
def test_hmm_emissions_of_every_class_at_once_are_hmmlearns(cov, monkeypatch):
    """``emission_loglik`` computes all class models together; each model's own ``_compute_log_likelihood`` is
    the reference, also for models of different sizes (padded with -inf) and in chunks of frames."""
    from manipred.models.baselines import hmm as hmm_mod

    rng = np.random.default_rng(7)
    seqs = [rng.normal(size=(30, 4)) + c for c in range(3) for _ in range(3)]
    models = [HMMBaseline(n_states=s, n_mix=m, covariance_type=cov, n_iter=3, pca_components=4, n_jobs=1)
              ._new_model(s, m, np.concatenate(seqs[3 * c:3 * c + 3]))
              .fit(np.concatenate(seqs[3 * c:3 * c + 3]), [30] * 3) for c, (s, m) in enumerate([(3, 2), (2, 2), (3, 1)])]
    Z = rng.normal(size=(23, 4))
    for chunk in (64, 1e-3):  # one chunk; a frame or so per chunk
        monkeypatch.setattr(hmm_mod, "_CHUNK_MB", chunk)
        got = hmm_mod.emission_loglik(models, Z)
        assert got.shape == (23, 3, 3)
        for k, m in enumerate(models):
            np.testing.assert_allclose(got[:, k, :m.n_components], m._compute_log_likelihood(Z), rtol=1e-14, atol=0)
            assert np.isneginf(got[:, k, m.n_components:]).all()
