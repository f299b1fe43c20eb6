"""The bad-input matrix: each case gives one clear line on stderr naming what and where, a non-zero exit,
no traceback, and no partial output left behind."""
from __future__ import annotations

import csv
import errno
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.data import synth
from manipred.data.manifest import write_dataset
from tests.conftest import make_feature_dataset


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> Path:
    return synth.generate("tiny", tmp_path_factory.mktemp("bad") / "tiny", progress=False,
                          subjects=2, reps=1)


def rewrite(root: Path, fn) -> None:
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    fn(rows)
    write_dataset(root, json.loads((root / "dataset.json").read_text()), rows)


def config(tmp: Path, root: Path, **data) -> Path:
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": "boxes",
                    "cache_dir": str(tmp / "cache"), **data},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    tmp.mkdir(parents=True, exist_ok=True)
    p = tmp / "cfg.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def feats(tmp: Path) -> Path:
    return make_feature_dataset(tmp / "feats", subjects=2, reps=1)


def vids(tmp: Path, videos: Path) -> Path:
    dst = tmp / "vids"
    shutil.copytree(videos, dst)
    return dst


def first_video(root: Path) -> Path:
    return sorted((root / "videos").iterdir())[0]


# Each case: (id, setup(tmp, videos) -> argv, expected text in the error line)
def _manifest_case(mutate):
    def setup(tmp, videos):
        root = feats(tmp)
        rewrite(root, mutate)
        return ["fit", "--config", str(config(tmp, root))]
    return setup


def _forces_case(edit):
    def setup(tmp, videos):
        root = feats(tmp)
        f = sorted((root / "forces").iterdir())[0]
        f.write_text(edit(f.read_text()))
        return ["fit", "--config", str(config(tmp, root))]
    return setup


def _video_case(damage):
    def setup(tmp, videos):
        root = vids(tmp, videos)
        damage(first_video(root))
        return ["fit", "--config", str(config(tmp, root))]
    return setup


def _volts(tmp, videos):
    root = feats(tmp)
    info = json.loads((root / "dataset.json").read_text())
    info["forces"] = {"unit": "volt", "glove": {"v_in": 5.0, "c1": 1.6, "c2": 0.05}}
    (root / "dataset.json").write_text(json.dumps(info))
    f = sorted((root / "forces").iterdir())[0]
    lines = f.read_text().splitlines()
    lines[2] = "-0.5,1,1,1"
    f.write_text("\n".join(lines) + "\n")
    return ["fit", "--config", str(config(tmp, root))]


def _dim_mismatch(tmp, videos):
    root = feats(tmp)
    p = sorted((root / "features").iterdir())[0]
    x = np.load(p)
    np.save(p, np.zeros((x.shape[0], x.shape[1] + 3), np.float32))
    return ["fit", "--config", str(config(tmp, root))]


def _ckpt_other_config(tmp, videos):
    a = make_feature_dataset(tmp / "a", subjects=2, reps=1, dim=12)
    b = make_feature_dataset(tmp / "b", subjects=2, reps=1, dim=20)
    assert main(["fit", "--config", str(config(tmp / "ta", a))]) == 0
    return ["test", "--config", str(config(tmp, b)), "--ckpt_path", str(tmp / "ta" / "run" / "model.ckpt")]


def _yaml_edit(edit):
    def setup(tmp, videos):
        p = config(tmp, feats(tmp))
        cfg = yaml.safe_load(p.read_text())
        edit(cfg)
        p.write_text(yaml.safe_dump(cfg))
        return ["fit", "--config", str(p)]
    return setup


def _disk_full(tmp, videos, monkeypatch=None):
    return ["fit", "--config", str(config(tmp, vids(tmp, videos)))]


def _plugin(tmp, videos):
    bad = tmp / "plug.py"
    bad.write_text("import nonexistent_module_xyz\n")
    return ["list", "--plugins", str(bad)]


def _empty_fold(tmp, videos):
    root = feats(tmp)
    rewrite(root, lambda rows: [r.update(split="train") for r in rows])
    return ["fit", "--config", str(config(tmp, root, split="predefined"))]


def _baseline(edit_data=None, name="hmm"):
    """A baseline config on the features dataset, after ``edit_data(root)`` damaged it."""
    def setup(tmp, videos):
        root = feats(tmp)
        if edit_data:
            edit_data(root)
        p = config(tmp, root)
        cfg = yaml.safe_load(p.read_text())
        cfg["model"] = {"class_path": "manipred.models.baselines.module.BaselineModule", "init_args": {"baseline": name}}
        p.write_text(yaml.safe_dump(cfg))
        return ["fit", "--config", str(p)]
    return setup


def _zero_features(root):  # a broken extractor: every frame identical
    for f in (root / "features").iterdir():
        np.save(f, np.zeros_like(np.load(f)))


def _nan_training_frame(root):  # s0 trains, s1 is held out (loso, last fold)
    f = sorted((root / "features").glob("s0_*.npy"))[0]
    x = np.load(f)
    x[3, 2] = np.nan
    np.save(f, x)


def _corrupt_ckpt(tmp) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    ckpt = tmp / "corrupt.ckpt"
    ckpt.write_bytes(b"PK\x03\x04 not really a checkpoint" * 50)
    return ckpt


PLUGIN = """
import torch
from torch import nn
from manipred.models.encoders import Encoder
from manipred.core.registry import register


@register("encoder", "bad_input_mean")
class BadInputMean(Encoder):
    def __init__(self, input_dim, hidden=8):
        super().__init__()
        self.proj, self.out_dim = nn.Linear(input_dim, hidden), hidden

    def forward(self, x, lengths=None):
        steps = torch.arange(1, x.shape[1] + 1, dtype=x.dtype)[None, :, None]
        return torch.tanh(self.proj(x)).cumsum(1) / steps
"""


def _ckpt_plugin_missing(tmp, videos):
    """Fit with an encoder from a plugin, then stream its checkpoint without --plugins."""
    from manipred.core import registry

    (tmp / "plug.py").write_text(PLUGIN)
    p = config(tmp / "fit", feats(tmp))
    cfg = yaml.safe_load(p.read_text())
    cfg["model"]["init_args"]["encoder"] = {"name": "bad_input_mean", "hidden": 8}
    p.write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(p), "--plugins", str(tmp / "plug.py")]) == 0
    del registry._REGISTRY["encoder"]["bad_input_mean"]  # a fresh process, without the plugin
    return ["stream", "--ckpt", str(tmp / "fit" / "run" / "model.ckpt"), "--source", str(first_video(videos)),
            "--jsonl", str(tmp / "out.jsonl")]


CASES = [
    ("missing-dataset-root", lambda t, v: ["fit", "--config", str(config(t, t / "nowhere"))], "dataset root is not a directory"),
    ("manifest-missing-column", _manifest_case(lambda rows: [r.pop("subject") for r in rows]), "missing column(s) subject"),
    ("unknown-label", _manifest_case(lambda rows: rows[0].update(action="juggle")), "'juggle' not among cup's declared actions"),
    ("touch-out-of-range", _manifest_case(lambda rows: rows[0].update(touch_frame="500")), "touch_frame: 500 outside"),
    ("duplicate-seq-id", _manifest_case(lambda rows: rows[1].update(seq_id=rows[0]["seq_id"])), "duplicate"),
    ("empty-dataset", _manifest_case(lambda rows: rows.clear()), "empty dataset"),
    ("force-rows-ne-frames", _forces_case(lambda t: t + "1,1,1,1\n"), "force rows but n_frames"),
    ("nan-force", _forces_case(lambda t: t.replace("\n", "\nnan,0,0,0\n", 1)), "NaN or inf force"),
    ("negative-volts", _volts, "negative voltage"),
    ("missing-video", _video_case(lambda p: p.unlink()), "does not exist"),
    ("corrupt-video", _video_case(lambda p: p.write_bytes(b"not a video at all" * 100)), "cannot open video"),
    ("zero-frame-video", _video_case(lambda p: p.write_bytes(b"")), "cannot open video"),
    ("truncated-video", _video_case(lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 3])), "truncated"),
    ("feature-dim-mismatch", _dim_mismatch, "feature dimension"),
    ("ckpt-from-other-config", _ckpt_other_config, "checkpoint expects 12-d features"),
    ("unknown-registry-name", _yaml_edit(lambda c: c["data"].update(backbone="hogg")), "unknown backbone 'hogg'; did you mean 'hog'"),
    ("unknown-component-arg", _yaml_edit(lambda c: c["model"]["init_args"]["encoder"].update(hiden=3)), "no argument 'hiden'"),
    ("misspelled-config-key", _yaml_edit(lambda c: c["data"].update(batch_sise=3)), "does not accept option 'data.batch_sise'"),
    ("wrong-value-type", _yaml_edit(lambda c: c["data"].update(batch_size="ten")), "data.batch_size"),
    ("unreadable-plugin", _plugin, "plug.py: cannot load"),
    ("output-dir-not-writable", _yaml_edit(lambda c: c["trainer"].update(default_root_dir="/etc/passwd/run")), "Not a directory"),
    ("empty-fold", _empty_fold, "needs rows with split=train and split=test"),
    ("unknown-fold", _yaml_edit(lambda c: c["data"].update(fold="s9")), "unknown fold 's9'"),
    ("data-force-model-moved", _yaml_edit(lambda c: c["data"].update(force_model={"ckpt": "f.ckpt"})),
     "data.force_model has moved: V+F is now model.init_args.force_stage"),
    ("force-stage-missing-no-config", _yaml_edit(lambda c: c["model"]["init_args"].update(
        force_stage={"ckpt": "nowhere/model.ckpt"})), "force_stage.ckpt nowhere/model.ckpt does not exist and no config"),
    ("force-stage-bad-keys", _yaml_edit(lambda c: c["model"]["init_args"].update(force_stage={"ckp": "m.ckpt"})),
     "force_stage needs keys ckpt"),
    ("missing-config-file", lambda t, v: ["fit", "--config", str(t / "none.yaml")], "does not exist"),
    ("unknown-synth-preset", lambda t, v: ["synth", "--preset", "madd", "--out", str(t / "s")], "unknown synth preset 'madd'"),
    ("unknown-command", lambda t, v: ["fti"], "unknown command 'fti'"),
    ("degenerate-baseline-fit", _baseline(_zero_features), "baseline 'hmm': the fit is degenerate (the training features do not vary"),
    ("nan-features", _baseline(_nan_training_frame, "svm"), "s0_cup_drink_0.npy: contains NaN or inf"),
    ("ckpt-plugin-missing", _ckpt_plugin_missing, "not registered: unknown encoder 'bad_input_mean'"),
    ("corrupt-ckpt-test", lambda t, v: ["test", "--config", str(config(t, feats(t))), "--ckpt_path", str(_corrupt_ckpt(t))],
     "corrupt.ckpt: cannot be read as a checkpoint"),
    ("corrupt-ckpt-stream", lambda t, v: ["stream", "--ckpt", str(_corrupt_ckpt(t)), "--source", str(first_video(v))],
     "corrupt.ckpt: cannot be read as a checkpoint"),
    ("corrupt-ckpt-export", lambda t, v: ["export", "--ckpt", str(_corrupt_ckpt(t)), "--out", str(t / "m.onnx")],
     "corrupt.ckpt: cannot be read as a checkpoint"),
    ("annotate-missing-root", lambda t, v: ["annotate", str(t / "nowhere"), "--no-browser"],
     "nowhere: dataset root is not a directory"),
    ("annotate-no-manifest", lambda t, v: ["annotate", str(t), "--no-browser"], "manifest.csv: missing"),
]


# ---- manipred import (bring your own recordings) -------------------------------------------------
_TS_HEAD = "@problemName T\n@classLabel true a b\n@data\n"


def _ts_case(train_body: str, test_body: str = "1,2,3:a\n2,3,4:b\n", out_exists: bool = False):
    def setup(tmp, videos):
        tr, te = tmp / "train.ts", tmp / "test.ts"
        tr.write_text(_TS_HEAD + train_body)
        te.write_text(_TS_HEAD + test_body)
        out = tmp / "imported"
        if out_exists:
            out.mkdir()
            (out / "manifest.csv").write_text("seq_id\n")
        return ["import", "ts", str(tr), str(te), "--out", str(out)]
    return setup


IMPORT_CASES = [
    ("import-unknown-kind", lambda t, v: ["import", "vidoes", str(t)], "unknown kind 'vidoes'"),
    ("ts-missing-value", _ts_case("1,?,3:a\n"), "train.ts line 4: dimension 1: '?' is not a number"),
    ("ts-undeclared-class", _ts_case("1,2,3:c\n"), "train.ts line 4: class 'c' not declared"),
    ("ts-bad-case-line", _ts_case("1,2,3:a\n", "hello\n"), "test.ts line 4: expected 'v,v,...:CLASS'"),
    ("import-existing-dataset", _ts_case("1,2,3:a\n", out_exists=True), "already holds a dataset (pass --force"),
]


def _clips_case(setup_dir, extra=()):
    """A folder with one good copy of a clip from the tiny synthetic set, plus what ``setup_dir`` adds."""
    def setup(tmp, videos):
        d = tmp / "clips"
        d.mkdir()
        shutil.copy(first_video(videos), d / "s1_cup_drink_1.mp4")
        setup_dir(d, videos)
        return ["import", "videos", str(d), "--pattern", "{subject}_{object}_{action}_{rep}.mp4",
                "--out", str(tmp / "imported"), *extra]
    return setup


def _features_case(array, labels_row=None):
    def setup(tmp, videos):
        d = tmp / "feats_in"
        d.mkdir()
        np.save(d / "x.npy", array)
        (tmp / "labels.csv").write_text("file,object,action\n" + (labels_row or "x.npy,cup,drink") + "\n")
        return ["import", "features", str(d), "--labels", str(tmp / "labels.csv"), "--out", str(tmp / "imported")]
    return setup


def _mat_case(tmp, videos):
    import scipy.io

    d = tmp / "feats_in"
    d.mkdir()
    scipy.io.savemat(d / "x.mat", {"a": np.zeros((4, 2)), "b": np.zeros((4, 2))})
    (tmp / "labels.csv").write_text("file,object,action\nx.mat,cup,drink\n")
    return ["import", "features", str(d), "--labels", str(tmp / "labels.csv"), "--out", str(tmp / "imported")]


def _box_gap_case(tmp, videos):
    root = vids(tmp, videos)
    rec = sorted((root / "boxes").iterdir())[0]
    lines = rec.read_text().splitlines()
    lines[1] = "1,2,," + ",".join(lines[1].split(",")[4:])
    rec.write_text("\n".join(lines) + "\n")
    return ["fit", "--config", str(config(tmp, root))]


IMPORT_CASES += [
    ("import-unreadable-video", _clips_case(lambda d, v: (d / "s2_cup_pour_1.mp4").write_bytes(b"x" * 99)),
     "s2_cup_pour_1.mp4: cannot open video"),
    ("import-name-off-pattern", _clips_case(lambda d, v: shutil.copy(first_video(v), d / "cup-drink.mp4")),
     "cup-drink.mp4: name does not match --pattern"),
    ("import-duplicate-id", _clips_case(lambda d, v: shutil.copy(first_video(v), d / "s1_cup_drink_1.avi"),
                                        ("--pattern", "{subject}_{object}_{action}_{rep}.{*}")),
     "s1_cup_drink_1.mp4: duplicate id 's1_cup_drink_1'"),
    ("import-pattern-unknown-field", _clips_case(lambda d, v: None, ("--pattern", "{who}_{object}_{action}.mp4")),
     "unknown field {who}"),
    ("import-unknown-box-format", _clips_case(lambda d, v: None, ("--box-format", "xywhz")),
     "--box-format 'xywhz': expected one of xyxy, xywh, cxcywh"),
    ("import-features-nan", _features_case(np.array([[0.0, 1.0], [np.nan, 0.0]])), "x.npy: NaN or inf at frame 1"),
    ("import-features-shape", _features_case(np.zeros(5)), "x.npy: shape (5,), expected 2-D T×D"),
    ("import-features-dtype", _features_case(np.array([[1 + 1j, 0], [0, 0]])), "dtype complex128 is not real numeric"),
    ("import-features-missing-file", _features_case(np.zeros((3, 2)), "nope.npy,cup,drink"), "nope.npy: file does not exist"),
    ("import-mat-which-variable", _mat_case, "holds variables a, b; choose one with --variable"),
    ("box-file-partial-row", _box_gap_case, "line 2: some coordinates empty, others not"),
]
CASES += IMPORT_CASES
# ---- end of manipred import cases --------------------------------------------------------------------------


FITS_FIRST = {"ckpt-from-other-config", "ckpt-plugin-missing"}  # these run a real ``fit`` before the bad input


@pytest.mark.parametrize("case", [pytest.param(c, id=c[0], marks=[pytest.mark.slow] if c[0] in FITS_FIRST else [])
                                  for c in CASES])
def test_bad_input(case, tmp_path, videos, capsys):
    name, setup, expected = case
    argv = setup(tmp_path, videos)
    capsys.readouterr()
    rc = main(argv)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("Seed set")]
    assert rc == 2
    assert len(err) == 1, err
    assert err[0].startswith("manipred: error: ") and expected in err[0], err[0]
    assert "Traceback" not in err[0]
    assert not (tmp_path / "run" / "metrics.json").exists()
    assert not list(tmp_path.rglob("*.tmp")), "no partial files"


def test_disk_full_while_writing_cache(tmp_path, videos, capsys, monkeypatch):
    import manipred.core.io as mio

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mio.np, "save", full)
    argv = _disk_full(tmp_path, videos)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "cannot write features (No space left on device)" in err and ".npy" in err
    assert not list((tmp_path / "cache").rglob("*.npy")) and not list(tmp_path.rglob("*.tmp"))
