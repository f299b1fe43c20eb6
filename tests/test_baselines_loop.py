"""``BaselineModule`` inside the Lightning loop: only the training fold reaches its training step and its fit,
and under DDP (2 CPU processes, gloo) every rank fits the same model on the whole training fold, so the
metrics and the tested sequences equal a single-process run's, with uneven shards."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.data.manifest import write_dataset
from tests.conftest import PINNED_RULE, make_feature_dataset


def _odd_dataset(root):
    """3 subjects x 6 classes x 3 reps, minus one training and one held-out (s2) sequence: 35 training and
    17 held-out sequences, so both the training and the test sampler pad one rank's share with a repeat."""
    make_feature_dataset(root, subjects=3, reps=3)
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    drop = {next(r["seq_id"] for r in rows if r["subject"] == "s0"), next(r["seq_id"] for r in rows if r["subject"] == "s2")}
    rows = [r for r in rows if r["seq_id"] not in drop]
    write_dataset(root, json.loads((root / "dataset.json").read_text()), rows)
    return root, sum(r["subject"] == "s2" for r in rows)


def _config(tmp, root, name, decision=None, **trainer):
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp / name), "accelerator": "cpu", **trainer},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.baselines.module.BaselineModule",
                     "init_args": {"baseline": {"name": "svm", "window": 8, "stride": 2, "pca_components": 8}}}}
    if decision is not None:
        cfg["decision"] = decision
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.slow
def test_svm_under_ddp_equals_single_process(tmp_path):
    """Seen failing on broken copies: (1) without ``ParameterFreeDDPStrategy`` the DDP run dies with
    "DistributedDataParallel is not needed ..."; (2) with ``gather_predictions`` keeping duplicates,
    n_sequences is 18 instead of 17; (3) with each rank fitting on its own share (no gathering, no broadcast)
    the run fails: the two ranks predict the repeated test sequence differently (``gather_predictions``)."""
    root, n_test = _odd_dataset(tmp_path / "feats")
    assert n_test == 17
    assert main(["fit", "--config", str(_config(tmp_path, root, "single"))]) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MANIPRED_WANDB": "0"}
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config",
                          str(_config(tmp_path, root, "ddp", strategy="ddp", devices=2))],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "MEMBER: 2/2" in out.stderr + out.stdout
    single = json.loads((tmp_path / "single" / "metrics.json").read_text())
    ddp = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert ddp["n_sequences"] == single["n_sequences"] == n_test
    assert ddp == single
    a = {p.seq_id: p for p in load_predictions(tmp_path / "single" / "predictions.npz")}
    b = {p.seq_id: p for p in load_predictions(tmp_path / "ddp" / "predictions.npz")}
    assert sorted(a) == sorted(b) and len(b) == n_test
    for sid in a:
        np.testing.assert_allclose(b[sid].probs, a[sid].probs, atol=1e-6)


@pytest.mark.slow
def test_no_held_out_subject_reaches_the_baseline(tmp_path, monkeypatch):
    """A spy on ``BaselineModule.training_step`` and on the baseline's ``fit``: every subject seen is a training
    subject, and the fit gets each training sequence exactly once. Seen failing when the module also fitted on
    the test fold (``_fit`` given ``trainer.datamodule.test_items`` appended): s2 reached the fit."""
    from manipred.models.baselines.module import BaselineModule
    from manipred.models.baselines.svm import SVMBaseline
    from manipred.data.manifest import load_dataset

    root, _ = _odd_dataset(tmp_path / "feats")
    steps, fitted = [], []
    real_step, real_fit = BaselineModule.training_step, SVMBaseline.fit

    def step_spy(self, batch, batch_idx):
        steps.extend(m["subject"] for m in batch["meta"])
        return real_step(self, batch, batch_idx)

    def fit_spy(self, sequences, targets, n_classes, allowed=None):
        fitted.extend(np.asarray(s) for s in sequences)
        return real_fit(self, sequences, targets, n_classes, allowed)

    monkeypatch.setattr(BaselineModule, "training_step", step_spy)
    monkeypatch.setattr(SVMBaseline, "fit", fit_spy)
    # a pinned rule trains no inner models, so every step and fit seen is the outer fit's (what the inner
    # models see is checked by tests/test_decision_fit.py's leakage test)
    assert main(["fit", "--config", str(_config(tmp_path, root, "spy", decision=PINNED_RULE))]) == 0
    records = load_dataset(root).records
    train = [r for r in records if r.subject != "s2"]  # loso, last fold: s2 held out
    assert set(steps) == {"s0", "s1"} and len(steps) == len(train)
    want = sorted(np.load(r.features).tobytes() for r in train)
    assert sorted(x.astype(np.float32).tobytes() for x in fitted) == want
