"""Online prediction: streaming == offline (outputs and the tuned decision), ONNX export, ``manipred stream``."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.core.errors import ConfigError
from manipred.decision import build as build_decision
from manipred.apps.online.predictor import OnlinePredictor

from tests.conftest import BOX_MP4  # noqa: E402


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny synthetic video dataset and an LSTM action+force model fitted on it (once per module), with the
    default decision rule (threshold, tuned on out-of-fold predictions of 3 inner models of the training fold)."""
    from manipred.data import synth
    from manipred.data.manifest import load_dataset

    tmp = tmp_path_factory.mktemp("online")
    root = synth.generate("tiny", tmp / "d", progress=False)
    cfg = {"seed_everything": 0,
           "plots": False, "trainer": {"max_epochs": 2, "default_root_dir": str(tmp / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": "camshift", "backbone": "hog",
                    "cache_dir": str(tmp / "cache")},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 16, "proj": 16},
                                   "heads": {"action": {"name": "action"}, "force": {"name": "force"}}}}}
    (tmp / "fit.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp / "fit.yaml")]) == 0
    run = tmp / "run"
    ds = load_dataset(root)
    metrics = json.loads((run / "metrics.json").read_text())
    return {"tmp": tmp, "ckpt": run / "model.ckpt", "preds": load_predictions(run / "predictions.npz"),
            "records": {r.seq_id: r for r in ds.records}, "cache": tmp / "cache", "metrics": metrics,
            "rule": build_decision(metrics["decision"]["rule"])}


# ------------------------------------------------------------------------------------------ equivalence
@pytest.mark.slow
def test_streaming_equals_offline(trained):
    """Outputs and decisions: the streaming predictor uses the rule fit tuned and stored in the checkpoint (the
    one metrics.json was computed with), and its decision frame equals the offline one. Broken on purpose once
    (the predictor built its rule from the untuned fallback): the rule comparison failed."""
    from manipred.data.manifest import read_boxes

    pred = OnlinePredictor.from_checkpoint(trained["ckpt"])
    rule = trained["rule"]
    assert rule.name == "threshold" and not rule.needs_tuning and trained["metrics"]["tuning"]["k_inner"] == 3
    assert pred.rule.spec() == rule.spec()
    decided = 0
    for off in trained["preds"][:6]:
        rec = trained["records"][off.seq_id]
        on = pred.predict_video(rec.video, boxes=read_boxes(rec), object=rec.object)
        assert on.probs.shape == off.probs.shape
        np.testing.assert_allclose(on.probs, off.probs, atol=1e-5, rtol=0)
        np.testing.assert_allclose(on.forces, off.forces, atol=1e-5, rtol=0)
        want = rule.decide(off.probs, off.mask).frame
        assert on.meta["decision_frame"] == want
        decided += want is not None
    assert decided > 0  # the comparison is not vacuous


@pytest.mark.slow
def test_frame_prediction_fields(trained):
    from manipred.data.video import iter_frames

    pred = OnlinePredictor.from_checkpoint(trained["ckpt"])
    rec = next(iter(trained["records"].values()))
    pred.reset(object="cup")
    for frame in iter_frames(rec.video):
        p = pred.step(frame)
    assert p.frame == rec.n_frames - 1 and p.time == pytest.approx(p.frame / 30.0)
    assert p.label in pred.class_names and abs(sum(p.probabilities.values()) - 1) < 1e-6
    assert p.forces.shape == (4,) and p.box.shape == (4,) and p.entropy >= 0
    assert set(p.latency_ms) == {"track", "crop", "backbone", "model", "total"}
    assert p.threshold == pred.rule.threshold and 0 <= p.confidence <= 1
    json.dumps(p.to_json())
    with pytest.raises(ConfigError, match="not one of the model's objects"):
        pred.reset(object="sponge")


def test_object_restricts_classes():
    from manipred.core import registry

    class Uniform:  # the allowed classes, equally likely
        has_force = False

        def reset(self):
            pass

        def step(self, feats, mask, n):
            return mask / mask.sum(), None

    names = ["cup/drink", "cup/pour", "box/open"]
    pred = OnlinePredictor(Uniform(), registry.build("tracker", "camshift"), registry.build("backbone", "hog"),
                           names, label_space="object")
    frame = np.full((72, 96, 3), 90, np.uint8)
    assert pred.step(frame, hint=[30, 20, 60, 50]).probs == pytest.approx([1 / 3] * 3)
    p = pred.step(frame, object="box")
    assert p.probs.tolist() == [0, 0, 1] and p.label == "box/open"
    everything = OnlinePredictor(Uniform(), registry.build("tracker", "camshift"), registry.build("backbone", "hog"),
                                 names, label_space="all")
    assert everything.step(frame, hint=[30, 20, 60, 50], object="box").probs == pytest.approx([1 / 3] * 3)


# ------------------------------------------------------------------------------------------ ONNX
@pytest.mark.slow
def test_onnx_export_matches_pytorch_step_by_step(trained, capsys):
    import onnx
    import onnxruntime as ort

    from manipred.apps.online.predictor import load_module

    out = trained["tmp"] / "model.onnx"
    assert main(["export", "--ckpt", str(trained["ckpt"]), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    meta = json.loads({p.key: p.value for p in onnx.load(str(out)).metadata_props}["manipred"])
    assert meta["inputs"] == ["x", "class_mask", "h_in", "c_in"]
    assert meta["outputs"] == ["probs", "forces", "h_out", "c_out"]
    assert not list(out.parent.glob(".model.onnx*"))  # no temp file left
    net = load_module(trained["ckpt"], torch.load(str(trained["ckpt"]), weights_only=False)).net
    off = trained["preds"][0]
    feats = np.load(next(trained["cache"].glob(f"*/{off.seq_id}-*.npy"))).astype(np.float32)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    for mask in (np.ones((1, 5), bool), np.array([[True, False, True, True, False]])):
        state = [np.zeros((1, 1, 16), np.float32)] * 2
        tstate = net.encoder.initial_state(1)
        for t, x in enumerate(feats):
            probs, forces, *state = sess.run(None, {"x": x[None], "class_mask": mask, "h_in": state[0],
                                                    "c_in": state[1]})
            with torch.no_grad():
                o, tstate = net.step(torch.from_numpy(x[None]), tstate, torch.from_numpy(mask))
            np.testing.assert_allclose(probs, torch.softmax(o["action"], -1).numpy(), atol=1e-5, rtol=0)
            np.testing.assert_allclose(forces, o["force"].numpy(), atol=1e-5, rtol=0)
            if mask.all():  # and the offline per-frame outputs of the same checkpoint
                np.testing.assert_allclose(probs[0], off.probs[t], atol=1e-5, rtol=0)
            else:
                assert (probs[0, ~mask[0]] == 0).all()


@pytest.mark.parametrize("encoder", [{"name": "gru", "hidden": 8, "proj": 8, "layers": 2},
                                     {"name": "tcn", "hidden": 8, "proj": 6, "levels": 3},
                                     {"name": "minirocket", "dilations": 2, "biases": 2}])
@pytest.mark.slow
def test_onnx_gru_and_tcn_state(tmp_path, encoder):
    """Also the input normalisation and minirocket's fitted biases (fit_data on training series), its ring
    buffer wrapping (24 frames > 8 * 2 + 1)."""
    import onnxruntime as ort

    from manipred.models.network import ManipulationNet
    from manipred.apps.online.export import export_step, initial_state

    torch.manual_seed(0)
    net = ManipulationNet(12, 5, 4, encoder, {"action": "action", "force": "force"}).eval()
    net.fit_data([torch.randn(n, 12) * 2 + 0.5 for n in (10, 17, 20)])
    meta = export_step(net, tmp_path / "m.onnx", 12, 5)
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    X = torch.randn(1, 24, 12)  # longer than the TCN's receptive field (15): the buffer wraps
    with torch.no_grad():
        off = net(X)
    state = initial_state(net.encoder)
    for t in range(24):
        probs, forces, *state = sess.run(None, {"x": X[:, t].numpy(), "class_mask": np.ones((1, 5), bool),
                                                **dict(zip(meta["inputs"][2:], state))})
        np.testing.assert_allclose(probs[0], torch.softmax(off["action"][0, t], -1).numpy(), atol=1e-5, rtol=0)
        np.testing.assert_allclose(forces[0], off["force"][0, t].numpy(), atol=1e-5, rtol=0)


# ------------------------------------------------------------------------------------------ manipred stream
def _frames_of(path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


@pytest.mark.slow
def test_stream_cli_synthetic_clip(trained, tmp_path, capsys):
    off = trained["preds"][1]
    rec = trained["records"][off.seq_id]
    jl, vid = tmp_path / "out" / "s.jsonl", tmp_path / "out" / "s.mp4"
    assert main(["stream", "--ckpt", str(trained["ckpt"]), "--source", str(rec.video), "--jsonl", str(jl),
                 "--video", str(vid), "--object", "cup", "--boxes", str(rec.boxes)]) == 0
    assert "streamed" in capsys.readouterr().err
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(lines) == rec.n_frames == _frames_of(vid)
    assert {"frame", "time", "label", "probabilities", "entropy", "forces", "converged", "box", "latency_ms",
            "dropped", "confidence", "threshold"} <= set(lines[0])
    assert [x["frame"] for x in lines] == list(range(rec.n_frames))
    probs = np.array([[x["probabilities"][c] for c in off.class_names] for x in lines])
    np.testing.assert_allclose(probs, off.probs, atol=1e-5, rtol=0)  # same as offline (hint boxes given)
    forces = np.array([[x["forces"][f] for f in ("ring", "middle", "pointer", "thumb")] for x in lines])
    np.testing.assert_allclose(forces, off.forces, atol=1e-5, rtol=0)
    d = trained["rule"].decide(off.probs, off.mask).frame
    assert [x["converged"] for x in lines] == [d is not None and t >= d for t in range(rec.n_frames)]
    assert sorted(p.name for p in jl.parent.iterdir()) == ["s.jsonl", "s.mp4"]  # no temp files left


@pytest.mark.slow
def test_stream_decision_override(trained, tmp_path):
    """--decision replaces the checkpoint's rule; one with parameters left to tune is refused."""
    off = trained["preds"][1]
    rec = trained["records"][off.seq_id]
    jl = tmp_path / "s.jsonl"
    assert main(["stream", "--ckpt", str(trained["ckpt"]), "--source", str(rec.video), "--jsonl", str(jl),
                 "--object", "cup", "--boxes", str(rec.boxes), "--decision", "{name: stable, k: 2, threshold: 0.3}"]) == 0
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    d = build_decision({"name": "stable", "k": 2, "threshold": 0.3}).decide(off.probs).frame
    assert [x["converged"] for x in lines] == [d is not None and t >= d for t in range(rec.n_frames)]
    assert {x["threshold"] for x in lines} == {0.3}
    with pytest.raises(ConfigError, match="not set and not tuned"):
        OnlinePredictor.from_checkpoint(trained["ckpt"], decision={"name": "threshold"})


@pytest.mark.slow
def test_stream_cli_real_video(trained, tmp_path):
    jl, vid = tmp_path / "b.jsonl", tmp_path / "b.mp4"
    assert main(["stream", "--ckpt", str(trained["ckpt"]), "--source", str(BOX_MP4), "--max-frames", "60",
                 "--jsonl", str(jl), "--video", str(vid)]) == 0
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(lines) == 60 and _frames_of(vid) == 60
    assert all(len(x["box"]) == 4 and x["latency_ms"]["total"] > 0 for x in lines)
    img = cv2.VideoCapture(str(vid)).read()[1]
    assert img.shape[0] == 480 and img.shape[1] > 640  # the frame plus the side panel


@pytest.mark.slow
def test_stream_camera_that_cannot_open(trained, capfd):
    assert main(["stream", "--ckpt", str(trained["ckpt"]), "--source", "camera:99"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err == ["manipred: error: camera:99: cannot open camera (no such device, or it is busy or not permitted)"]


@pytest.mark.slow
def test_stream_crash_leaves_no_half_file(trained, tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(4):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((72, 96, 3), 60 * i, np.uint8))
    (frames / "4.png").write_bytes(b"not an image")
    out = tmp_path / "out"
    rc = main(["stream", "--ckpt", str(trained["ckpt"]), "--source", str(frames), "--jsonl", str(out / "x.jsonl"),
               "--video", str(out / "x.mp4")])
    assert rc == 2 and "4.png: cannot read frame image" in capsys.readouterr().err
    assert not out.exists() or not list(out.iterdir())


def test_realtime_reader_drops_stale_frames():
    import time

    from manipred.apps.online.cli import read_paced

    class Src:
        fps = 200.0

        def __init__(self):
            self.i = 0

        def read(self):
            self.i += 1
            return np.zeros((2, 2, 3), np.uint8) if self.i <= 60 else None

    got = []
    for fr in read_paced(Src()):
        got.append((fr.index, fr.dropped))
        time.sleep(0.02)  # 4 source frames per processed frame
    idx = [i for i, _ in got]
    assert idx == sorted(set(idx)) and got[-1][1] > 0
    assert len(got) + got[-1][1] <= 60 and got[-1][1] == idx[-1] + 1 - len(got)


def test_camera_reader_hands_out_the_newest_frame():
    import time

    from manipred.apps.online.cli import LatestFrameReader

    class Camera:  # 40 frames at ~200 frames/s, then unplugged
        fps = 200.0

        def __init__(self):
            self.i = 0

        def read(self):
            time.sleep(0.005)
            self.i += 1
            return np.full((2, 2, 3), self.i, np.uint8) if self.i <= 40 else None

    reader = LatestFrameReader(Camera())
    got = []
    for fr in reader:
        got.append((fr.index, fr.dropped, int(fr.image[0, 0, 0])))
        time.sleep(0.02)  # slower than the camera
    reader.close()
    idx = [i for i, _, _ in got]
    assert idx == sorted(set(idx)) and all(v == i + 1 for i, _, v in got)
    assert got[-1][1] > 0 and got[-1][1] == idx[-1] + 1 - len(got)
