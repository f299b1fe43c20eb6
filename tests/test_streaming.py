"""Streaming equals offline beyond the LSTM-with-boxes case of test_online.py: a baseline, CamShift started
by its skin detector (no box files at all) and ``label_space: all`` (no object given to the stream)."""
import csv

import numpy as np
import pytest
import yaml

from manipred.cli import main
from manipred.contract import load_predictions
from manipred.data import synth
from manipred.data.manifest import load_dataset
from manipred.online.predictor import OnlinePredictor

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
    "svm": ("manipred.baselines.module.BaselineModule", {"baseline": {"name": "svm", "pca_components": 16}}),
    "lstm": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}),
}


@pytest.mark.parametrize("kind", list(MODELS))
def test_stream_equals_offline_without_boxes_and_all_classes(kind, noboxes, tmp_path):
    """Broken once by making the streaming predictor reset its tracker only at construction (not in reset):
    the second clip's boxes, hence features and probabilities, differed from the offline ones."""
    class_path, init = MODELS[kind]
    cfg = {"trainer": {"max_epochs": 2, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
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
