"""``manipred sweep``: hyperparameter sweeps as an Optuna study, one ``manipred fit`` (or ``crossval``)
subprocess per trial, shared by any number of workers through an Optuna storage (docs/SWEEPS.md).

Modules: ``spec`` (SWEEP.yaml), ``check`` (every value through fit's parser), ``study`` (storage, sampler),
``pruning`` (the Lightning callback), ``trial`` (a trial's id, config, command and metrics), ``runner`` (the
study's objective), ``leaderboard``, ``wandb_bridge`` and ``cli``."""
from manipred.training.sweep.cli import main

__all__ = ["main"]
