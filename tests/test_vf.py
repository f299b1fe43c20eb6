"""V+F as model composition: a frozen force network inside ``ManipulationNet`` (``force_stage``) whose clamped
forces are appended to the features. Offline, step-by-step streaming and the ONNX step must agree, the stage
must stay frozen while the action model trains, and a V+F checkpoint must carry the stage (weights and
architecture) so it reloads, predicts and exports after the force checkpoint is gone."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

from manipred.models.network import ManipulationNet


def _nets(encoder="lstm"):
    torch.manual_seed(0)
    enc = {"name": encoder, "hidden": 8, "proj": 6, **({"levels": 2} if encoder == "tcn" else {})}
    stage = ManipulationNet(12, 5, 4, enc, {"force": "force"})
    return stage, ManipulationNet(12, 5, 4, {"name": "lstm", "hidden": 8, "proj": 8},
                                  {"action": "action", "force": "force"}, force_stage=stage)


def test_inputs_append_the_stages_clamped_forces():
    """Broken once by appending the raw (unclamped) forces in ``append_forces``: the clamp assertion failed."""
    stage, net = _nets()
    with torch.no_grad():  # a force head with a large bias drives the raw forces out of [0, 1]
        stage.heads["force"].fc.bias.copy_(torch.tensor([3.0, -3.0, 0.5, 0.2]))
    x = torch.randn(2, 9, 12)
    got = net.inputs(x)
    assert got.shape == (2, 9, 16) and net.encoder.proj.in_features == 16
    assert torch.equal(got[..., :12], x)
    raw = stage(x)["force"]
    assert torch.equal(got[..., 12:], raw.clamp(0, 1))
    assert (got[..., 12] == 1).all() and (got[..., 13] == 0).all()


def test_force_stage_is_frozen_while_the_action_model_trains():
    """Broken once by leaving out ``requires_grad_(False)`` in ``ManipulationNet``: the requires_grad assertion
    failed (the weights stayed only because ``inputs`` runs the stage under no_grad). And once by removing the
    ``train`` override: the stage was in training mode with the action model (its dropout on)."""
    torch.manual_seed(0)
    stage = ManipulationNet(12, 5, 4, {"name": "tcn", "hidden": 8, "proj": 6, "levels": 2, "dropout": 0.5},
                            {"force": "force"})
    net = ManipulationNet(12, 5, 4, "lstm", {"action": "action"}, force_stage=stage)
    before = {k: v.clone() for k, v in stage.state_dict().items()}
    net.train()
    assert net.training and not stage.training and not any(m.training for m in stage.modules())
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=0.1)
    for _ in range(3):
        opt.zero_grad()
        net(torch.randn(2, 7, 12))["action"].sum().backward()
        opt.step()
    for k, v in stage.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert all(not p.requires_grad for p in stage.parameters())


@pytest.mark.parametrize("encoder", ["lstm", "tcn"])
def test_step_and_onnx_equal_offline(encoder, tmp_path):
    """The V+F net frame by frame (``initial_state``/``step``, as ``OnlinePredictor`` runs it) and its ONNX step
    (the force stage's state first, ``force_stage.`` names) give the offline outputs.

    Broken once by swapping the order of the returned state in ``_NetStep`` (``enc_state + new_state``): the
    ONNX probabilities differed from the offline ones (assert_allclose on probs, lstm case)."""
    import onnxruntime as ort

    from manipred.apps.online.export import export_step

    stage, net = _nets(encoder)
    net.eval()
    X = torch.randn(1, 20, 12)
    with torch.no_grad():
        off = net(X)
        state = net.initial_state(1)
        for t in range(20):
            o, state = net.step(X[:, t], state)
            np.testing.assert_allclose(o["action"].numpy(), off["action"][:, t].numpy(), atol=1e-5, rtol=0)
            np.testing.assert_allclose(o["force"].numpy(), off["force"][:, t].numpy(), atol=1e-5, rtol=0)
    meta = export_step(net, tmp_path / "vf.onnx", 12, 5)
    assert meta["inputs"][2].startswith("force_stage.") and meta["feature_dim"] == 12
    sess = ort.InferenceSession(str(tmp_path / "vf.onnx"), providers=["CPUExecutionProvider"])
    st = [np.zeros([1 if d == "B" else d for d in s["shape"]], np.float32) for s in meta["state"]]
    for t in range(20):
        probs, forces, *st = sess.run(None, {"x": X[:, t].numpy(), "class_mask": np.ones((1, 5), bool),
                                             **dict(zip(meta["inputs"][2:], st))})
        np.testing.assert_allclose(probs[0], torch.softmax(off["action"][0, t], -1).numpy(), atol=1e-5, rtol=0)
        np.testing.assert_allclose(forces[0], off["force"][0, t].numpy(), atol=1e-5, rtol=0)


@pytest.mark.slow
def test_vf_checkpoint_is_self_contained(tmp_path, capsys):
    """``fit`` trains stage 1 (its checkpoint is missing) and then the action model; with the force checkpoint
    deleted, the V+F checkpoint still reloads (``load_from_checkpoint``), reproduces the run's predictions and
    exports to ONNX (the stage's state inside), and ``test --ckpt_path`` still evaluates it.

    Broken once by leaving ``manipred_force_stage`` out of ``on_save_checkpoint``: reloading failed with
    "checkpoint has model.force_stage but no manipred_force_stage"."""
    import onnx

    from manipred.apps.cli import main
    from manipred.core.contract import load_predictions
    from manipred.features.datamodule import SequenceDataModule, collate
    from manipred.models.module import ManipulationModule
    from tests.conftest import make_feature_dataset, vf_configs

    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=2)
    data = {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4}
    cfg, fckpt = vf_configs(tmp_path, data, epochs=1)
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    assert "V+F: training the force stage" in capsys.readouterr().out
    assert fckpt.is_file()
    fckpt.unlink()

    ckpt = tmp_path / "run" / "model.ckpt"
    module = ManipulationModule.load_from_checkpoint(ckpt, map_location="cpu", weights_only=False).eval()
    assert module.net.force_stage is not None and module.dims.input_dim == 12
    dm = SequenceDataModule(**data)
    dm.setup("test")
    offline = {p.seq_id: p for p in load_predictions(tmp_path / "run" / "predictions.npz")}
    with torch.inference_mode():
        for p in module.predict_batch(collate(dm.test_items)):
            np.testing.assert_allclose(p.probs, offline[p.seq_id].probs, atol=1e-6, rtol=0)

    assert main(["export", "--ckpt", str(ckpt), "--out", str(tmp_path / "vf.onnx")]) == 0
    meta = json.loads({p.key: p.value for p in onnx.load(str(tmp_path / "vf.onnx")).metadata_props}["manipred"])
    assert meta["feature_dim"] == 12 and meta["inputs"][2:4] == ["force_stage.h_in", "force_stage.c_in"]

    assert main(["test", "--config", str(tmp_path / "cfg.yaml"), "--ckpt_path", str(ckpt),
                 "--trainer.default_root_dir", str(tmp_path / "retest")]) == 0
    again = {p.seq_id: p for p in load_predictions(tmp_path / "retest" / "predictions.npz")}
    for sid, p in offline.items():
        np.testing.assert_allclose(again[sid].probs, p.probs, atol=1e-6, rtol=0)
