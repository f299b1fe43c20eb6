"""Fresh-process round trip: a checkpoint written by ``fit`` is reloaded by ``manipred predict`` and by
``manipred test --ckpt_path`` in new processes (nothing cached in memory), for the paper's LSTM, both
baselines and the example plugin encoder; their per-frame outputs equal the fit's ``predictions.npz``."""
import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from tests.conftest import REPO, make_feature_dataset

pytestmark = pytest.mark.slow

MODELS = {
    "lstm": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}),
    "svm": ("manipred.models.baselines.module.BaselineModule", {"baseline": {"name": "svm", "pca_components": 8}}),
    "hmm": ("manipred.models.baselines.module.BaselineModule",
            {"baseline": {"name": "hmm", "pca_components": 4, "n_states": 2, "n_mix": 1}}),
    "plugin": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "running_mean", "hidden": 8}}),
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_feature_dataset(tmp_path_factory.mktemp("rt") / "d", subjects=3, reps=2)


def cli(*args):
    env = {**os.environ, "MANIPRED_WANDB": "0"}
    return subprocess.run([sys.executable, "-m", "manipred.apps.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def predict_then_test(base, pred_dir, test_dir):
    """``manipred predict`` then ``manipred test`` in one new process (one interpreter start, not two)."""
    code = ("import sys; from manipred.apps.cli import main; a = sys.argv[1:-2]; "
            "sys.exit(main(['predict', *a, '--trainer.default_root_dir=' + sys.argv[-2]]) or "
            "main(['test', *a, '--trainer.default_root_dir=' + sys.argv[-1]]))")
    env = {**os.environ, "MANIPRED_WANDB": "0"}
    return subprocess.run([sys.executable, "-c", code, *base, str(pred_dir), str(test_dir)], capture_output=True,
                          text=True, env=env, timeout=300)


def assert_same(a, b):
    pa, pb = load_predictions(a), load_predictions(b)
    assert [p.seq_id for p in pa] == [p.seq_id for p in pb] and len(pa) > 0
    for x, y in zip(pa, pb):
        np.testing.assert_allclose(x.probs, y.probs, atol=1e-6, rtol=0)
        np.testing.assert_array_equal(x.mask, y.mask)
        if x.forces is not None:
            np.testing.assert_allclose(x.forces, y.forces, atol=1e-6, rtol=0)


@pytest.mark.parametrize("kind", list(MODELS))
def test_predict_and_test_in_a_new_process_equal_the_fit(kind, data, tmp_path):
    """Broken once by not loading the baseline's fitted state in BaselineModule.on_load_checkpoint: the new
    process failed ('svm: not fitted'); and once by replacing the checkpoint's weights with the freshly
    initialised ones in ManipulationModule.on_load_checkpoint: the LSTM's predictions differed from the fit's.
    The plugin part was seen failing before a frames folder replaced box.mp4 as the source (the decoder's
    own warning made it two lines)."""
    class_path, init = MODELS[kind]
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "fit"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(data)}, "batch_size": 4},
           "model": {"class_path": class_path, "init_args": init}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    plugins = ["--plugins", str(REPO / "plugins")] if kind == "plugin" else []
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml"), *plugins]) == 0
    ckpt = tmp_path / "fit" / "model.ckpt"
    base = ["--config", str(tmp_path / "cfg.yaml"), *plugins, "--ckpt_path", str(ckpt)]
    p = predict_then_test(base, tmp_path / "pred", tmp_path / "test")
    assert p.returncode == 0, p.stderr[-2000:]
    assert_same(tmp_path / "fit" / "predictions.npz", tmp_path / "pred" / "predictions.npz")
    assert_same(tmp_path / "fit" / "predictions.npz", tmp_path / "test" / "predictions.npz")
    fit_m, test_m = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("fit", "test"))
    for k in ("acc_frame", "acc_video", "n_sequences"):
        assert test_m[k] == pytest.approx(fit_m[k], abs=1e-9)
    if kind == "plugin":  # the plugin's checkpoint without --plugins: one line naming the missing encoder
        frames = tmp_path / "frames"
        frames.mkdir()
        for i in range(3):
            cv2.imwrite(str(frames / f"{i:03d}.png"), np.full((48, 64, 3), 90, np.uint8))
        r = cli("stream", "--ckpt", str(ckpt), "--source", str(frames))
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1 and "running_mean" in err[0], r.stderr[-2000:]
