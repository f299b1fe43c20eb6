"""End-to-end causality: for every model kind, a checkpoint written by ``fit`` predicts, on a clip cut at
frame t, exactly the first t+1 rows of what it predicts on the full clip (no frame sees the future), also
when the cut clip shares a padded batch with longer ones."""
import numpy as np
import pytest
import torch
import yaml

from manipred.apps.cli import main
from manipred.features.datamodule import SequenceDataModule, collate
from manipred.apps.online.predictor import load_module
from tests.conftest import make_feature_dataset

pytestmark = pytest.mark.slow

MODELS = {
    "lstm": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}),
    "gru": ("manipred.models.module.ManipulationModule", {"encoder": {"name": "gru", "hidden": 8, "proj": 8}}),
    "tcn": ("manipred.models.module.ManipulationModule",
            {"encoder": {"name": "tcn", "hidden": 8, "proj": 8, "levels": 3}}),
    "minirocket": ("manipred.models.module.ManipulationModule",
                   {"encoder": {"name": "minirocket", "dilations": 2, "biases": 2}}),
    "svm": ("manipred.models.baselines.module.BaselineModule", {"baseline": {"name": "svm", "pca_components": 8}}),
    "hmm": ("manipred.models.baselines.module.BaselineModule",
            {"baseline": {"name": "hmm", "pca_components": 4, "n_states": 2, "n_mix": 1}}),
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_feature_dataset(tmp_path_factory.mktemp("causal") / "d", subjects=2, reps=2)


@pytest.mark.parametrize("kind", list(MODELS))
def test_prediction_on_a_cut_clip_is_a_prefix_of_the_full_clips(kind, data, tmp_path):
    """Broken once by adding to the recurrent encoders' input the reversed cumulative sum of the projected
    features (frame t then saw frames after t): the lstm's cut-clip rows differed from the full clip's.
    V+F has its own test below."""
    class_path, init = MODELS[kind]
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "fit"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(data)}, "batch_size": 4},
           "model": {"class_path": class_path, "init_args": init}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    ckpt = tmp_path / "fit" / "model.ckpt"
    module = load_module(ckpt, torch.load(ckpt, map_location="cpu", weights_only=False))
    dm = SequenceDataModule(dataset={"name": "manifest", "root": str(data)}, batch_size=4)
    dm.setup("test")
    items = dm.test_items[:3]
    with torch.inference_mode():
        full = module.predict_batch(collate(items))
        for t in (0, 4, 11):
            cut = [{**items[0], "features": np.asarray(items[0]["features"])[: t + 1],
                    "forces": items[0]["forces"][: t + 1]}, *items[1:]]  # padded next to longer clips
            got = module.predict_batch(collate(cut))[0]
            assert got.probs.shape[0] == t + 1
            np.testing.assert_allclose(got.probs, full[0].probs[: t + 1], atol=1e-6, rtol=0)
            alone = module.predict_batch(collate(cut[:1]))[0]
            np.testing.assert_allclose(alone.probs, full[0].probs[: t + 1], atol=1e-6, rtol=0)


def test_vf_prediction_on_a_cut_clip_is_a_prefix_of_the_full_clips(data, tmp_path):
    """V+F end to end: a force LSTM fitted by ``fit``, then an action LSTM fitted on its predicted forces
    (``model.init_args.force_stage``). A clip cut at frame t goes through both stages inside the model (the
    force network on the cut backbone features, its forces appended, the action network) and must give the
    first t+1 rows of the full clip's probabilities.

    Broken once by making ``SequenceDataModule._predicted_forces`` divide each clip's clamped forces by that
    clip's per-finger maximum (frame t then saw the force peak after t): the cut clip's rows differed from the
    full clip's at t=0 (assert_allclose, padded case: "Mismatched elements: 3 / 6 (50%)", max absolute
    difference 2.4e-04 against atol 1e-06). Broken again the same way in ``ManipulationNet.inputs`` (forces
    divided by their maximum over the padded time axis) after V+F moved into the model: failed at t=0 too."""
    root = {"name": "manifest", "root": str(data)}
    force_cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "force"), "accelerator": "cpu"},
                 "data": {"dataset": root, "batch_size": 4},
                 "model": {"class_path": "manipred.models.module.ManipulationModule",
                           "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8},
                                         "heads": {"force": {"name": "force"}}}}}
    (tmp_path / "force.yaml").write_text(yaml.safe_dump(force_cfg))
    fckpt = tmp_path / "force" / "model.ckpt"
    vf = {"dataset": root, "batch_size": 4}
    stage = {"config": str(tmp_path / "force.yaml"), "ckpt": str(fckpt)}
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "fit"), "accelerator": "cpu"},
           "data": vf, "model": {"class_path": "manipred.models.module.ManipulationModule",
                                 "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8},
                                               "force_stage": stage}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0  # trains the force model first
    assert fckpt.is_file()
    ckpt = tmp_path / "fit" / "model.ckpt"
    module = load_module(ckpt, torch.load(ckpt, map_location="cpu", weights_only=False))
    dm = SequenceDataModule(**vf)
    dm.setup("test")
    n_forces = len(dm.dims.fingers)
    assert module.dims.input_dim == dm.dims.input_dim == 12  # the data gives backbone features ...
    assert module.net.encoder.proj.in_features == 12 + n_forces  # ... and the model appends its stage's forces
    items = dm.test_items[:3]
    raw = np.asarray(items[0]["features"])  # the plain backbone features
    with torch.inference_mode():
        full = module.predict_batch(collate(items))
        for t in (0, 4, 11):
            cut = [{**items[0], "features": raw[: t + 1].copy(), "forces": items[0]["forces"][: t + 1]}]
            x = torch.from_numpy(cut[0]["features"])[None]
            assert module.net.inputs(x).shape == (1, t + 1, 12 + n_forces)  # stage 1 on the cut clip only
            got = module.predict_batch(collate(cut + items[1:]))[0]  # padded next to longer clips
            np.testing.assert_allclose(got.probs, full[0].probs[: t + 1], atol=1e-6, rtol=0)
            alone = module.predict_batch(collate(cut))[0]
            np.testing.assert_allclose(alone.probs, full[0].probs[: t + 1], atol=1e-6, rtol=0)
