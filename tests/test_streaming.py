"""Streaming equals offline beyond the LSTM-with-boxes case of test_online.py: a baseline, V+F (an action
model fed by a force model's predicted forces), CamShift started by its skin detector (no box files at all)
and ``label_space: all`` (no object given to the stream)."""
import csv

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.data import synth
from manipred.data.manifest import load_dataset
from manipred.apps.online.predictor import OnlinePredictor
from tests.conftest import vf_configs

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def noboxes(tmp_path_factory):
    """The tiny rendered set with the ``boxes`` column removed from its manifest."""
    root = synth.generate("tiny", tmp_path_factory.mktemp("stream") / "tiny", progress=False)
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    fields = [f for f in rows[0] if f != "boxes"]
    with open(root / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    assert all(r.boxes is None for r in load_dataset(root).records)
    return root


MODELS = {
    "svm": ("manipred.models.baselines.module.BaselineModule", {"baseline": {"name": "svm", "pca_components": 16}}),
    "lstm": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}),
}


@pytest.mark.parametrize("kind", list(MODELS))
def test_stream_equals_offline_without_boxes_and_all_classes(kind, noboxes, tmp_path):
    """Broken once by making ``OnlinePredictor.reset`` call ``self.tracker.reset()`` only the first time (at
    construction), so the second streamed clip began with the first clip's CamShift window and colour model:
    both cases failed on that clip (assert_allclose: svm "Mismatched elements: 138 / 140 (98.6%)", max absolute
    difference 0.82; lstm "137 / 140 (97.9%)", max absolute difference 2.0e-03)."""
    class_path, init = MODELS[kind]
    cfg = {"plots": False, "trainer": {"max_epochs": 2, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(noboxes)}, "tracker": "camshift",
                    "backbone": {"name": "hog", "input_size": 64}, "cache_dir": str(tmp_path / "cache"),
                    "label_space": "all", "batch_size": 4},
           "model": {"class_path": class_path, "init_args": init}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    offline = load_predictions(tmp_path / "run" / "predictions.npz")
    records = {r.seq_id: r for r in load_dataset(noboxes).records}
    pred = OnlinePredictor.from_checkpoint(tmp_path / "run" / "model.ckpt")
    for off in offline[:3]:
        on = pred.predict_video(records[off.seq_id].video)  # no boxes, no object: every class is allowed
        assert on.probs.shape == off.probs.shape
        np.testing.assert_allclose(on.probs, off.probs, atol=1e-5, rtol=0)


def test_vf_stream_equals_offline(noboxes, tmp_path):
    """V+F: a force LSTM fitted by ``fit`` on the rendered set, then an action LSTM fitted on its predicted
    forces (``model.init_args.force_stage``, trained first by ``fit``); the streaming predictor (force network
    stepped frame by frame inside the action network, its clamped forces appended to the features) must give
    the offline run's probabilities for every test clip, streamed one after another, each with its object given
    (``label_space: object``). The force checkpoint is deleted first: the V+F checkpoint holds the stage.

    Broken once by making ``NetStepper.reset`` keep the force network's recurrent state (``prestate``) from
    the previous clip: the second streamed clip failed (assert_allclose: "Mismatched elements: 35 / 140 (25%)",
    max absolute difference 7.6e-05 against atol 1e-05; the 2-epoch models are weak, so the margin is small).
    Broken again after V+F became ``force_stage`` by making ``ManipulationNet.step`` keep the force stage's
    state on the net (ignoring the state passed in, so ``reset`` no longer cleared it): the second streamed
    clip failed the same way ("Mismatched elements: 35 / 140 (25%)", max absolute difference 7.6e-05)."""
    data = {"dataset": {"name": "manifest", "root": str(noboxes)}, "tracker": "camshift",
            "backbone": {"name": "hog", "input_size": 64}, "cache_dir": str(tmp_path / "cache"), "batch_size": 4}
    cfg, fckpt = vf_configs(tmp_path, data, epochs=2, action_data={**data, "label_space": "object"})
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0  # trains the force model first
    assert fckpt.is_file()
    fckpt.unlink()  # the V+F checkpoint carries the force stage's architecture and weights
    offline = load_predictions(tmp_path / "run" / "predictions.npz")
    records = {r.seq_id: r for r in load_dataset(noboxes).records}
    pred = OnlinePredictor.from_checkpoint(tmp_path / "run" / "model.ckpt")
    assert pred.stepper.net.force_stage is not None  # the force network runs in the stream
    assert pred.input_dim == pred.backbone.feature_dim  # the stream feeds backbone features ...
    assert pred.stepper.net.encoder.proj.in_features == pred.backbone.feature_dim + len(pred.fingers)  # ... + forces
    for off in offline[:3]:
        rec = records[off.seq_id]
        on = pred.predict_video(rec.video, object=rec.object)
        assert on.probs.shape == off.probs.shape
        np.testing.assert_allclose(on.probs, off.probs, atol=1e-5, rtol=0)
