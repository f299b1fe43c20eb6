"""``manipred sweep``: hyperparameter sweeps as an Optuna study, one isolated ``manipred fit`` (or ``crossval``)
subprocess per trial, shareable by any number of workers through an Optuna storage, with a leaderboard of the
whole study. The SWEEP.yaml format, the options and what is written: docs/SWEEPS.md.

One module per job: ``spec`` (SWEEP.yaml), ``check`` (every value through fit's parser), ``study`` (storage,
sampler, pruner), ``pruning`` (the Lightning callback), ``overlay`` (a trial's values in the base config),
``trial`` (id, record, metrics), ``runner`` (ask, run, tell), ``leaderboard``, ``wandb_bridge``, ``cli``.
"""
from manipred.training.sweep.cli import main
from manipred.training.sweep.overlay import overlay
from manipred.training.sweep.runner import run_sweep
from manipred.training.sweep.spec import Param, SweepSpec, load_spec, parse_spec
from manipred.training.sweep.trial import Trial, short_names, trial_id
from manipred.training.sweep.wandb_bridge import run_trial, to_wandb_spec

__all__ = ["Param", "SweepSpec", "Trial", "load_spec", "main", "overlay", "parse_spec", "run_sweep",
           "run_trial", "short_names", "to_wandb_spec", "trial_id"]
