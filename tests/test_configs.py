"""Every YAML in configs/ runs through the real CLI, shrunk to the tiny synthetic preset and one epoch."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from manipred.apps.cli import main
from tests.conftest import REPO

CONFIGS = sorted(p for p in (REPO / "configs").rglob("*.yaml") if "sweeps" not in p.parts)
MAD_TINY = {"name": "synth", "preset": "tiny"}
HAF_TINY = {"name": "synth", "preset": "tiny", "overrides": {"vocabulary": "haf", "objects": ["cup"], "unit": "volt"}}


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    return tmp_path_factory.mktemp("configs")


def shrink(cfg_path: Path, shared: Path, out: Path) -> Path:
    """The same config with tiny data, 1 epoch, a private run dir, and a test-sized backbone."""
    cfg = yaml.safe_load(cfg_path.read_text())
    data = cfg["data"]
    haf = data["dataset"].get("preset") == "haf"
    data["dataset"] = {**(HAF_TINY if haf else MAD_TINY), "root": str(shared / ("haf-tiny" if haf else "mad-tiny"))}
    data["cache_dir"] = str(shared / "cache")
    bb = data.get("backbone")
    if isinstance(bb, dict) and bb.get("precision") in ("bf16", "auto"):
        # fp32 (auto is bf16 on an AMX CPU): bf16 convolutions run 4-19x slower than fp32 on a CPU without AMX
        # (VGG16's 15.5 GFLOP a patch took minutes); bf16 is checked against fp32 in test_backbones
        data["backbone"] = bb = {**bb, "precision": "fp32"}
    if isinstance(bb, dict) and bb.get("name") == "vgg16":
        data["backbone"] = {**bb, "pretrained": False}  # the test has no ImageNet VGG16 weights
    if isinstance(bb, dict) and bb.get("name") in ("vgg16", "efficientnet_lite0", "timm") and not haf:
        # CNNs cost 0.4-15 GFLOP a patch: a smaller clip set keeps these tests to seconds (VGG16, 15.5: smaller still)
        vgg = bb["name"] == "vgg16"
        small = {"subjects": 2, "reps": 1, "frames": [12, 12] if vgg else [12, 16]}
        if vgg:
            small["actions"] = {"cup": ["drink", "pound"]}
        data["dataset"] = {**MAD_TINY, "root": str(shared / ("mad-vgg" if vgg else "mad-cnn")), "overrides": small}
    init = cfg["model"].get("init_args") or {}
    if "force_stage" in init:
        force_cfg = shrink(REPO / init["force_stage"]["config"], shared, out / "force")
        init["force_stage"] = {"config": str(force_cfg), "ckpt": str(out / "force" / "run" / "model.ckpt")}
    cfg["trainer"].update(max_epochs=1, default_root_dir=str(out / "run"), accelerator="cpu")
    out.mkdir(parents=True, exist_ok=True)
    path = out / cfg_path.name
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_every_config_is_covered():
    names = {p.relative_to(REPO / "configs").as_posix() for p in CONFIGS}
    assert {"quickstart.yaml", "mad_hog_lstm.yaml", "mad_effnet_lstm.yaml", "mad_vgg16_lstm.yaml",
            "haf_force_lstm.yaml", "mad_vf.yaml", "joint_vf.yaml", "baselines/svm_hog.yaml",
            "baselines/hmm_hog.yaml"} <= names


@pytest.mark.slow
@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda p: p.relative_to(REPO / "configs").as_posix())
def test_config_runs(cfg, shared, tmp_path):
    path = shrink(cfg, shared, tmp_path)
    assert main(["fit", "--config", str(path)]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    heads = yaml.safe_load(cfg.read_text())["model"]["init_args"].get("heads", {"action": None})
    if "action" in heads:
        assert 0.0 <= m["acc_video"] <= 1.0
    if "force" in heads:
        assert set(m["force_mae_per_finger"]) == {"ring", "middle", "pointer", "thumb"}
