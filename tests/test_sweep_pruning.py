"""A sweep trial's pruning callback: it reports the per-epoch value to the trial's study and stops training when
the median pruner says so; without a study in the environment it does nothing."""
from __future__ import annotations

import json

import lightning.pytorch as pl
import optuna
import pytest
import torch

from manipred.training.sweep.pruning import PRUNED_FILE, OptunaPruning


class _Rising(pl.LightningModule):
    """A loss that gets worse every epoch: 10, 11, 12, ..."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch, batch_idx):
        return (self.w * batch[0]).sum() ** 2

    def on_train_epoch_end(self) -> None:
        self.log("train/loss", 10.0 + self.current_epoch)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.ones(4, 1)), batch_size=2)


def _fit(callback, epochs=5):
    trainer = pl.Trainer(max_epochs=epochs, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, callbacks=[callback])
    trainer.fit(_Rising())
    return trainer


@pytest.mark.parametrize("direction, negate", [("minimize", False), ("maximize", True)])
def test_pruning_stops_a_trial(tmp_path, monkeypatch, direction, negate):
    """Broken on purpose once: _report without ``trainer.should_stop = True`` -> all five epochs ran."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(study_name="s", storage=url, direction=direction)
    sign = -1.0 if negate else 1.0  # an earlier trial whose loss stayed at 1 (better than 10 either way)
    study.add_trial(optuna.trial.create_trial(value=sign * 1.0, intermediate_values={e: sign * 1.0 for e in range(5)}))
    trial = study.ask()
    for k, v in (("MANIPRED_OPTUNA_STORAGE", url), ("MANIPRED_OPTUNA_STUDY", "s"),
                 ("MANIPRED_OPTUNA_TRIAL", str(trial.number))):
        monkeypatch.setenv(k, v)
    trainer = _fit(OptunaPruning("train/loss", negate=negate, n_startup_trials=1, trial_dir=str(tmp_path)))
    assert trainer.current_epoch == 1  # stopped after its first epoch
    assert json.loads((tmp_path / PRUNED_FILE).read_text()) == {"epoch": 0, "train/loss": 10.0}
    frozen = optuna.load_study(study_name="s", storage=url).trials[trial.number]
    assert frozen.intermediate_values == {0: sign * 10.0}


def test_without_a_study_nothing_is_reported(tmp_path, monkeypatch):
    for k in ("MANIPRED_OPTUNA_STORAGE", "MANIPRED_OPTUNA_STUDY", "MANIPRED_OPTUNA_TRIAL"):
        monkeypatch.delenv(k, raising=False)
    trainer = _fit(OptunaPruning("train/loss", n_startup_trials=0, trial_dir=str(tmp_path)), epochs=3)
    assert trainer.current_epoch == 3 and not (tmp_path / PRUNED_FILE).exists()


@pytest.mark.slow
def test_a_sweep_records_pruned_trials(tmp_path):
    """The whole path: the sweep adds the callback to each trial's fit, and tells the study PRUNED."""
    import csv
    import subprocess
    import sys

    import yaml

    from tests.conftest import PINNED_RULE, REPO, make_feature_dataset

    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump({
        "plots": False, "trainer": {"max_epochs": 6, "accelerator": "cpu"},
        "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
        "model": {"class_path": "manipred.models.module.ManipulationModule",
                  "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}, "decision": PINNED_RULE}))
    spec = tmp_path / "prune.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "p", "method": "random", "n_trials": 3, "seed": 1, "metric": {"name": "acc_frame"},
        "pruner": {"name": "median", "n_startup_trials": 1},
        "parameters": {"model.init_args.optimizer.init_args.lr": {"distribution": "log_uniform", "min": 1e-5,
                                                                  "max": 1e-1}}}))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "sweep", "--config", str(base), "--sweep", str(spec),
                        "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    study = optuna.load_study(study_name="p", storage=f"sqlite:///{out / 'study.db'}")
    trials = [t for t in study.trials if t.user_attrs.get("status") != "surplus"]
    pruned = [t for t in trials if t.state == optuna.trial.TrialState.PRUNED]
    assert pruned and len(trials) == 3
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert [r["status"] for r in rows] == sorted((r["status"] for r in rows), key=["done", "pruned"].index)
    for t in pruned:
        tdir = next((out / "trials").glob(f"{t.number:03d}-*"))
        epoch = json.loads((tdir / PRUNED_FILE).read_text())["epoch"]
        assert epoch < 5 and max(t.intermediate_values) == epoch  # training stopped there
