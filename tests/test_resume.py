"""Crash and resume: kill -9 in the middle of synth, fit and crossval, rerun, nothing lost or redone."""
import csv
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
from tests.conftest import PINNED_RULE, make_feature_dataset

pytestmark = pytest.mark.slow


def start(*args):
    env = {**os.environ, "MANIPRED_WANDB": "0"}
    return subprocess.Popen([sys.executable, "-m", "manipred.apps.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True, env=env)


def kill_when(proc, cond, timeout=900):  # generous: a loaded CI machine is slow, a working run is quick
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if cond():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.05)
    return False


def cfg(tmp_path, root, epochs, run="run", batch_size=4, encoder=None, decision=None):
    c = {"plots": False, "trainer": {"max_epochs": epochs, "default_root_dir": str(tmp_path / run), "accelerator": "cpu"},
         "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": batch_size},
         "model": {"class_path": "manipred.models.module.ManipulationModule",
                   "init_args": {"encoder": encoder or {"name": "lstm", "hidden": 8, "proj": 8}}}}
    if decision is not None:
        c["decision"] = decision
    p = tmp_path / f"{run}.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def train_rows(run):
    """(epoch, train/loss) of every training row of every CSV log in ``run``, per log version."""
    out = {}
    for f in sorted(run.glob("lightning_logs/version_*/metrics.csv")):
        rows = [r for r in csv.DictReader(open(f)) if r.get("train/loss")]
        out[f.parent.name] = [(int(r["epoch"]), float(r["train/loss"])) for r in rows]
    return out


def test_fit_killed_resumes_where_it_stopped_and_ends_as_an_uninterrupted_fit(tmp_path):
    """kill -9 mid-fit, rerun: the rerun resumes from last.ckpt, its metrics.csv starts at the epoch after
    the checkpoint's and runs to the end with no epoch twice, its losses are the uninterrupted run's, and the
    final metrics.json equals an uninterrupted fit's (TCN with dropout: training draws random numbers).
    Broken once by making before_fit ignore last.ckpt (a restart, not a resume): the rerun's CSV started at
    epoch 0. Broken once by seeding the training shuffle once per DataLoader (the old
    ``generator=manual_seed(seed)`` with shuffle=True, no EpochShuffle): the resumed losses and the final
    metrics differed from the uninterrupted run's."""
    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=2)
    E = 40
    tcn = {"name": "tcn", "hidden": 8, "proj": 8, "levels": 2, "dropout": 0.3}
    c = cfg(tmp_path, root, epochs=E, batch_size=8, encoder=tcn, decision=PINNED_RULE)  # what resumes is the training
    run, last = tmp_path / "run", tmp_path / "run" / "checkpoints" / "last.ckpt"
    assert kill_when(start("fit", "--config", str(c)), last.is_file), "the fit should be killed mid-training"
    epoch_at_kill = torch.load(last, weights_only=False)["epoch"]
    assert epoch_at_kill < E - 2 and not (run / "metrics.json").exists()
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config", str(c)], capture_output=True,
                         text=True, env={**os.environ, "MANIPRED_WANDB": "0"})
    assert out.returncode == 0, out.stderr
    assert "resuming the unfinished fit" in out.stdout
    logs = train_rows(run)
    rerun = logs[max(logs, key=lambda v: int(v.split("_")[1]))]
    assert [e for e, _ in rerun] == list(range(epoch_at_kill + 1, E)), "continues at the next epoch, no duplicates"
    ref = cfg(tmp_path, root, epochs=E, run="ref", batch_size=8, encoder=tcn, decision=PINNED_RULE)
    assert subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config", str(ref)], capture_output=True,
                          env={**os.environ, "MANIPRED_WANDB": "0"}).returncode == 0
    (uninterrupted,) = train_rows(tmp_path / "ref").values()
    assert rerun == uninterrupted[epoch_at_kill + 1:]
    assert json.loads((run / "metrics.json").read_text()) == json.loads((tmp_path / "ref" / "metrics.json").read_text())


def test_crossval_killed_keeps_finished_folds(tmp_path):
    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=1)
    c = cfg(tmp_path, root, epochs=2, decision=PINNED_RULE)
    out = tmp_path / "cv"
    first_done = lambda: any(out.glob("folds/*/fold.done"))  # noqa: E731
    assert kill_when(start("crossval", "--config", str(c), "--out", str(out)), first_done)
    done_before = sorted(p.parent.name for p in out.glob("folds/*/fold.done"))
    assert 1 <= len(done_before) < 3
    rerun = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "crossval", "--config", str(c), "--out", str(out)],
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
    done = synth.run("tiny", out, progress=False)
    assert 0 < done.skipped and len(done.rendered) < 30
    assert len(load_dataset(out).records) == 30
