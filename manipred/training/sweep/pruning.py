"""Pruning a sweep trial from inside its fit. The sweep adds :class:`OptunaPruning` to the trial's
``trainer.callbacks`` and names the study in the environment (``ENV``); without it the callback does nothing,
so a trial's saved config reruns as a plain fit."""
from __future__ import annotations

import math
import os
from pathlib import Path

from lightning.pytorch.callbacks import EarlyStopping

from manipred.core.io import write_json

PRUNED_FILE = "pruned.json"
ENV = ("MANIPRED_OPTUNA_STORAGE", "MANIPRED_OPTUNA_STUDY", "MANIPRED_OPTUNA_TRIAL")


class OptunaPruning(EarlyStopping):
    """Reports ``monitor`` (negated when ``negate``, so it runs the study's way) to the trial after every
    training epoch and stops the fit when the study's median pruner says so.

    An EarlyStopping by type only: Lightning calls those after the module's own ``on_train_epoch_end``, where
    the model logs its epoch means (``train/loss``); a plain callback would see the previous epoch's."""

    def __init__(self, monitor: str = "train/loss", negate: bool = False, n_startup_trials: int = 5,
                 n_warmup_steps: int = 0, trial_dir: str | None = None) -> None:
        super().__init__(monitor=monitor, check_on_train_epoch_end=True)
        self.negate, self.trial_dir, self.trial = negate, trial_dir, None
        self.n_startup_trials, self.n_warmup_steps = n_startup_trials, n_warmup_steps

    def _connect(self):
        if self.trial is None and all(os.environ.get(k) for k in ENV):
            import optuna

            from manipred.training.sweep.study import open_storage

            url, name, number = (os.environ[k] for k in ENV)
            storage = open_storage(url)
            study = optuna.load_study(study_name=name, storage=storage, sampler=optuna.samplers.RandomSampler(),
                                      pruner=optuna.pruners.MedianPruner(self.n_startup_trials, self.n_warmup_steps))
            trial_id = storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(name),
                                                                       int(number))
            self.trial = optuna.trial.Trial(study, trial_id)
        return self.trial

    def on_validation_end(self, trainer, pl_module) -> None:
        pass  # once per training epoch, below, also in fits without validation

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        value, prune = trainer.callback_metrics.get(self.monitor), False
        value = float(value) if value is not None and math.isfinite(float(value)) else None
        if trainer.is_global_zero and value is not None and self._connect() is not None:
            self.trial.report(-value if self.negate else value, trainer.current_epoch)
            prune = self.trial.should_prune()
        if trainer.strategy.broadcast(prune, src=0):
            if trainer.is_global_zero and self.trial_dir:
                write_json(Path(self.trial_dir) / PRUNED_FILE, {"epoch": trainer.current_epoch, self.monitor: value})
            trainer.should_stop = True
