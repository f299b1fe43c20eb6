"""No silent degenerate fits: the small-data HMM case (10 classes x 5 sequences, 1 channel, lengths 30-360 of
quantised sensor counts) gives a usable model or one line; NaN/inf never reaches a metrics file."""
from __future__ import annotations

import json
import logging
import pickle

import numpy as np
import pytest
import yaml

from manipred.models.baselines import HMMBaseline, SVMBaseline
from manipred.models.baselines import hmm as hmm_mod
from manipred.models.baselines.base import DegenerateFitError, restricted_softmax
from manipred.apps.cli import main
from manipred.core.contract import SequencePrediction
from manipred.data.manifest import write_dataset
from manipred.core.errors import DataError, ManipredError


def quantised_set(seed: int, n_classes: int = 10, per_class: int = 5):
    """One channel of integer sensor counts: three plateaus at class-specific levels, +-1 count of jitter,
    30-360 steps. Few distinct values, so plain maximum-likelihood EM collapses variances to 0 (NaN)."""
    rng = np.random.default_rng(seed)
    seqs, ys = [], []
    for c in range(n_classes):
        levels = np.array([c % 4, c // 4 + 1, (3 * c) % 5]) * 2
        for _ in range(per_class):
            T = int(rng.integers(30, 361))
            cuts = np.sort(rng.integers(1, T, size=2))
            x = np.repeat(levels, np.diff(np.r_[0, cuts, T])) + rng.choice([-1, 0, 0, 0, 1], size=T)
            seqs.append(x[:, None].astype(np.float64))
            ys.append(c)
    return seqs, np.array(ys)


def test_small_quantised_hmm_is_not_degenerate(caplog):
    """Seen failing with the health check disabled (``hmm._degenerate`` returning ''): the plain EM fit keeps
    NaN weights/covariances, every probability row is NaN and every sequence is predicted as class 0 (acc
    0.10), a silent wrong answer."""
    tr, ytr = quantised_set(0)
    te, yte = quantised_set(1)
    assert len(tr) == 50 and {s.shape[1] for s in tr} == {1} and 30 <= min(map(len, tr)) <= max(map(len, tr)) <= 360
    with caplog.at_level(logging.WARNING, logger="manipred.models.baselines"):
        model = HMMBaseline().fit(tr, ytr, 10)
    for m in model.models_.values():
        for name in ("startprob_", "transmat_", "weights_", "means_", "covars_"):
            assert np.isfinite(getattr(m, name)).all()
        assert np.asarray(m.covars_).min() >= model.min_covar / 100
    probs = [model.predict_frames(s) for s in te]
    assert all(np.isfinite(p).all() for p in probs)
    pred = np.array([p[-1].argmax() for p in probs])
    assert len(set(pred)) >= 5  # not a constant prediction
    assert (pred == yte).mean() > 0.5  # chance 0.1
    notice = [r.getMessage() for r in caplog.records if r.name == "manipred.models.baselines"]
    assert len(notice) == 1 and "regularised" in notice[0], notice  # one logged line says what was adapted
    fresh = HMMBaseline()  # the adapted class models (states, priors) survive the checkpoint state
    fresh.load_state_dict(pickle.loads(pickle.dumps(model.state_dict())))
    np.testing.assert_array_equal(fresh.predict_frames(te[0]), probs[0])


def test_still_degenerate_fails_in_one_line_naming_the_class(monkeypatch):
    """Seen failing when ``_fit_class`` returned the last model instead of raising."""
    tr, ytr = quantised_set(0, n_classes=3, per_class=2)
    monkeypatch.setattr(hmm_mod, "_degenerate", lambda *a, **k: "NaN or inf in covars")
    with pytest.raises(DegenerateFitError) as e:
        HMMBaseline(n_iter=2, n_jobs=1).fit(tr, ytr, 3)  # the patch lives in this process
    msg = str(e.value)
    assert "\n" not in msg and "baseline 'hmm'" in msg and "class 0" in msg and "NaN or inf in covars" in msg
    assert "class 'cup/drink'" in str(e.value.named(["cup/drink", "cup/pound", "cup/shake"]))


@pytest.mark.parametrize("cls", [SVMBaseline, HMMBaseline])
def test_features_that_do_not_vary_fail(cls):
    seqs = [np.zeros((40, 6)) for _ in range(4)]
    with pytest.raises(DegenerateFitError, match="training features do not vary"):
        cls().fit(seqs, [0, 0, 1, 1], 2)


@pytest.mark.parametrize("cls", [SVMBaseline, HMMBaseline])
def test_nan_features_are_refused(cls):
    seqs = [np.random.default_rng(i).normal(size=(40, 6)) for i in range(4)]
    seqs[2][5, 1] = np.nan
    with pytest.raises(DataError, match="training sequence 2 holds NaN"):
        cls().fit(seqs, [0, 0, 1, 1], 2)


def test_nan_logits_are_not_turned_into_a_uniform_answer():
    """Seen failing with the old rule (any non-finite row max -> uniform): a NaN model looked like 'no idea'."""
    mask = np.array([True, True, False])
    out = restricted_softmax(np.array([[np.nan, 1.0, 0.0], [-np.inf, -np.inf, 3.0], [np.inf, 0.0, 0.0]]), mask)
    assert np.isnan(out[0]).all() and np.isnan(out[2]).any()
    np.testing.assert_array_equal(out[1], [0.5, 0.5, 0.0])  # no allowed class has a model: uniform, as before


def test_sequence_prediction_rejects_nan_and_inf():
    ok = np.full((4, 2), 0.5)
    for bad, name in ((np.nan, "probs"), (np.inf, "probs"), (np.nan, "forces")):
        p, f = ok.copy(), np.zeros((4, 4))
        (p if name == "probs" else f)[2, 1] = bad
        with pytest.raises(ManipredError, match=f"sequence s7: the predicted {name} hold NaN or inf \\(from frame 2\\)"):
            SequencePrediction("s7", p, 0, ["a", "b"], forces=f)


def _sensor_dataset(root, seed=0):
    """The small-data shape as a dataset: 10 classes of one object, subjects s0-s4 one sequence per class each
    (5 training sequences per class), s5 held out."""
    actions = {"sensor": [f"a{c}" for c in range(10)]}
    (root / "features").mkdir(parents=True)
    rows = []
    for s in range(6):
        seqs, ys = quantised_set(seed + s, per_class=1)
        for x, c in zip(seqs, ys):
            sid = f"s{s}_a{c}"
            np.save(root / "features" / f"{sid}.npy", x.astype(np.float32))
            rows.append({"seq_id": sid, "subject": f"s{s}", "object": "sensor", "action": f"a{c}",
                         "n_frames": len(x), "touch_frame": 0, "features": f"features/{sid}.npy"})
    write_dataset(root, {"name": "sensor", "actions": actions}, rows)
    return root


@pytest.mark.slow
def test_small_sensor_set_through_fit(tmp_path):
    """End to end (``manipred fit`` with the default HMM): a non-degenerate result. Seen failing with the health
    check disabled: the NaN probabilities stop the run (SequencePrediction); with the old uniform rule for NaN
    rows in ``restricted_softmax`` back as well, metrics.json says acc_video 0.10, a silent answer."""
    root = _sensor_dataset(tmp_path / "sensor")
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "fold": "s5", "batch_size": 10},
           "model": {"class_path": "manipred.models.baselines.module.BaselineModule", "init_args": {"baseline": "hmm"}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["n_sequences"] == 10 and m["acc_video"] > 0.5  # chance 0.1
