"""``manipred sweep``: hyperparameter sweeps as an Optuna study, one ``manipred fit`` (or ``crossval``)
subprocess per trial, shared by any number of workers through an Optuna storage (docs/SWEEPS.md)."""
from __future__ import annotations

from typing import Optional

import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import write_text
from manipred.training.parsing import parser
from manipred.training.sweep.runner import run_sweep
from manipred.training.sweep.spec import load_spec
from manipred.training.sweep.trial import split_overrides
from manipred.training.sweep.wandb_bridge import run_trial, to_wandb_spec


def main(argv: list[str]) -> int:
    p = parser("sweep", (
        "Run an Optuna study of fit (or crossval) trials over a base config, resumable, with a leaderboard. "
        "SWEEP.yaml: method grid | random | tpe (Optuna's samplers), n_trials (the whole study's, over every "
        "worker), pruner median | none (stops a trial from its per-epoch train/loss, or pruner.monitor), "
        "parameters (dotted keys: lists of values or {distribution: uniform | log_uniform | int_uniform, min, "
        "max}); format: docs/SWEEPS.md. Options of fit's config (--trainer.max_epochs 5, --data.fold s02) go to "
        "every trial."))
    p.add_argument("--config", type=Optional[str], default=None, help="the base fit config (BASE.yaml)")
    p.add_argument("--sweep", type=Optional[str], default=None, help="the sweep spec (SWEEP.yaml)")
    p.add_argument("--out", type=Optional[str], default=None,
                   help="sweep folder (default runs/sweeps/<sweep file name>); with --to-wandb: a file to write")
    p.add_argument("--workers", type=int, default=1, help="trials this process runs at the same time")
    p.add_argument("--storage", type=Optional[str], default=None,
                   help="Optuna storage URL of the study (default sqlite:///DIR/study.db): sqlite:///F, "
                        "postgresql://..., mysql://... or journal:FILE (a shared file system); every "
                        "`manipred sweep` given the same --storage and sweep name works on one study of n_trials")
    p.add_argument("--metric", type=Optional[str], default=None,
                   help="sort by this metrics.json key (default: the spec's metric, else acc_video)")
    p.add_argument("--mode", type=Optional[str], default=None,
                   help="max or min (default: the spec's goal, else min for *mae/*rmse/earliness, max otherwise)")
    p.add_argument("--crossval", action="store_true", help="each trial is a crossval over every fold")
    p.add_argument("--dry-run", "--dry_run", dest="dry_run", action="store_true",
                   help="check every parameter's values with fit's parser, print the plan, run nothing")
    p.add_argument("--no-prepare", "--no_prepare", dest="no_prepare", action="store_true",
                   help="with --workers > 1, do not run `manipred extract` on the base config first")
    p.add_argument("--prepare", action="store_true",
                   help="run `manipred extract` on the base config first, also with one worker")
    p.add_argument("--top", type=int, default=5, help="leaderboard rows printed at the end")
    p.add_argument("--to-wandb", "--to_wandb", dest="to_wandb", type=Optional[str], default=None,
                   help="print SWEEP.yaml converted to a `wandb sweep` config (needs --config for its command)")
    p.add_argument("--trial", type=Optional[str], default=None,
                   help="run one trial from a JSON file of dotted key -> value (what wandb agent passes)")
    argv, overrides = split_overrides(list(argv))
    a = p.parse_args(argv)
    if a.mode not in (None, "max", "min"):
        raise ConfigError(f"--mode must be max or min, got {a.mode!r}")
    if not a.config:
        raise ConfigError("--to-wandb needs --config BASE.yaml (the base config the wandb command runs)"
                          if a.to_wandb else "manipred sweep needs --config BASE.yaml (and --sweep SWEEP.yaml)")
    if a.to_wandb:
        text = yaml.safe_dump(to_wandb_spec(load_spec(a.to_wandb), a.config, a.crossval, overrides=overrides),
                              sort_keys=False)
        if a.out:
            write_text(a.out, text)
            print(f"wrote {a.out}; next: wandb sweep {a.out} && wandb agent ENTITY/PROJECT/SWEEP_ID")
        else:
            print(text, end="")
        return 0
    if a.trial:
        return run_trial(a.config, a.trial, a.out, a.crossval, overrides)
    if not a.sweep:
        raise ConfigError("manipred sweep needs --sweep SWEEP.yaml (the parameters to sweep; see docs/SWEEPS.md)")
    trials = run_sweep(a.config, a.sweep, a.out, workers=a.workers, metric=a.metric, mode=a.mode,
                       crossval=a.crossval, dry_run=a.dry_run, top=a.top, storage=a.storage, overrides=overrides,
                       prepare=False if a.no_prepare else (True if a.prepare else None))
    return 0 if a.dry_run or all(t.status in ("done", "pruned", "running") for t in trials) else 1
