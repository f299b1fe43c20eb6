"""Crash and resume: kill -9 in the middle of synth, fit and crossval, rerun, nothing lost or redone."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml

from manipred.data import synth
from manipred.data.manifest import load_dataset
from tests.conftest import make_feature_dataset

pytestmark = pytest.mark.slow


def start(*args):
    env = {**os.environ, "MANIPRED_WANDB": "0"}
    return subprocess.Popen([sys.executable, "-m", "manipred.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True, env=env)


def kill_when(proc, cond, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if cond():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.05)
    return False


def cfg(tmp_path, root, epochs):
    c = {"trainer": {"max_epochs": epochs, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
         "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
         "model": {"class_path": "manipred.models.module.ManipulationModule",
                   "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def test_fit_killed_resumes_from_last_checkpoint(tmp_path):
    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=4)
    c = cfg(tmp_path, root, epochs=300)
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"

    def progressed():
        return last.is_file()

    assert kill_when(start("fit", "--config", str(c)), progressed), "the fit should be killed mid-training"
    time.sleep(0.2)
    epoch_at_kill = torch.load(last, weights_only=False)["epoch"]
    assert epoch_at_kill < 250
    out = subprocess.run([sys.executable, "-m", "manipred.cli", "fit", "--config", str(c)], capture_output=True,
                         text=True, env={**os.environ, "MANIPRED_WANDB": "0"})
    assert out.returncode == 0, out.stderr
    assert "resuming the unfinished fit" in out.stdout
    final = torch.load(tmp_path / "run" / "model.ckpt", weights_only=False)
    assert final["epoch"] == 300 and (tmp_path / "run" / "metrics.json").is_file()


def test_crossval_killed_keeps_finished_folds(tmp_path):
    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=1)
    c = cfg(tmp_path, root, epochs=2)
    out = tmp_path / "cv"
    first_done = lambda: any(out.glob("folds/*/fold.done"))  # noqa: E731
    assert kill_when(start("crossval", "--config", str(c), "--out", str(out)), first_done)
    done_before = sorted(p.parent.name for p in out.glob("folds/*/fold.done"))
    assert 1 <= len(done_before) < 3
    rerun = subprocess.run([sys.executable, "-m", "manipred.cli", "crossval", "--config", str(c), "--out", str(out)],
                           capture_output=True, text=True, env={**os.environ, "MANIPRED_WANDB": "0"})
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.count("done before, skipped") == len(done_before)
    folds = json.loads((out / "metrics.json").read_text())["folds"]
    assert len(folds) == 3 and all(f["seconds"] > 0 for f in folds.values())  # kept across the resume


def test_synth_killed_resumes_without_redoing(tmp_path):
    out = tmp_path / "tiny"
    videos = lambda: len(list((out / "videos").glob("*.mp4"))) if (out / "videos").is_dir() else 0  # noqa: E731
    assert kill_when(start("synth", "--preset", "tiny", "--out", str(out)), lambda: videos() >= 5)
    assert not (out / "manifest.csv").exists(), "the manifest is written last"
    synth.generate("tiny", out, progress=False)
    assert 0 < synth.LAST_RUN["skipped"] and len(synth.LAST_RUN["rendered"]) < 30
    assert len(load_dataset(out).records) == 30
