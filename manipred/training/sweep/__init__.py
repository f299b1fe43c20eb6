"""``manipred sweep``: offline-first hyperparameter sweeps, one isolated ``manipred fit`` (or ``crossval``)
subprocess per trial, resumable, with a leaderboard at the end.

Usage::

    manipred sweep --config BASE.yaml --sweep SWEEP.yaml [--out DIR] [--workers N]
                   [--metric acc_video] [--mode max|min] [--crossval] [--dry-run] [--top 5] [--no-prepare]
                   [--trainer.max_epochs 5 --data.fold s02 ...]      # fit's options, passed to every trial
    manipred sweep --to-wandb SWEEP.yaml --config BASE.yaml [--crossval] [--out wandb_sweep.yaml]

SWEEP.yaml
----------
::

    name: quickstart-grid            # optional (default: the --out folder's name)
    description: hidden x lr         # optional, free text
    method: grid                     # grid | random
    n_trials: 8                      # random only: how many configurations to draw
    seed: 0                          # random only: the draws are reproducible from it (default 0)
    metric: {name: acc_video, goal: maximize}   # optional; goal maximize | minimize
    parameters:                      # dotted config keys, exactly as in BASE.yaml / on the fit command line
      model.init_args.encoder.hidden: [32, 64, 128]            # a list: the values to try
      model.init_args.optimizer.init_args.lr:                  # random: a distribution
        {distribution: log_uniform, min: 1.0e-4, max: 1.0e-2}
      trainer.max_epochs: 20                                   # a scalar (or {value: x}): fixed in every trial

A parameter is a list of values, ``{values: [...]}`` (categorical), ``{value: x}`` or a scalar (constant), or,
for ``method: random`` only, ``{distribution: uniform | log_uniform | int_uniform, min, max}``
(``log_uniform`` takes min/max as the values themselves, both > 0; ``int_uniform`` includes both ends).
Grid search is the product of every list in the order written; random search draws ``n_trials``
configurations with ``random.Random(seed)`` (floats rounded to 4 significant digits), so raising ``n_trials``
keeps the earlier draws and only adds trials. To sweep a value that is itself a list, wrap it:
``{values: [[1, 2], [3]]}``. Any other key, a missing ``parameters``, or a section other than the ones a fit
config has -> one-line ``ConfigError``.

How a trial runs
----------------
Each trial is a normal run directory ``DIR/trials/<trial_id>/`` (``<trial_id>`` is readable and deterministic
from the swept values plus a short hash of all of them, e.g. ``hidden=64-lr=0.001-3fa2c1``). The swept values
are merged into the base config and the touched top-level sections are written, whole, to
``<trial>/sweep_params.yaml``; the trial then runs as::

    python -m manipred.apps.cli fit --config BASE.yaml --config <trial>/sweep_params.yaml \\
        --trainer.default_root_dir=<trial>
    python -m manipred.apps.cli crossval --config BASE.yaml --config <trial>/sweep_params.yaml --out <trial>  # --crossval

(A second config file rather than ``--a.b.c=value`` flags: values keep their YAML types, lists and mappings
work, and a key inside a free-form mapping such as ``encoder: {name: lstm, hidden: 64}`` stays an int.)
Trials run ``--workers`` at a time (default 1; each gets ``OMP_NUM_THREADS = cpus // workers`` unless set);
with more than one worker ``manipred extract`` runs once first (``--no-prepare``: not) so trials do not
generate/track/cache the base config's data concurrently. A trial's stdout/stderr go to ``<trial>/log.txt``
(appended, one header per attempt).
Options of a fit config given to ``manipred sweep`` (``--trainer.max_epochs 5``,
``--model.init_args.encoder.hidden 32``, ``--data.fold s02``, ``--seed_everything=3``: any ``--<section>...``
option that ``fit`` accepts) are appended, as ``--key=value``, to every trial's command (and to the
``--to-wandb`` command), so they override both config files (on a crossval trial ``--data.fold F`` runs fold F
only). An option on a swept key, or ``--trainer.default_root_dir``, is a one-line error, and so is
reusing DIR with other options than its ``trials.json`` records.
A trial whose folder has ``metrics.json`` is skipped, so an interrupted sweep is resumed by running the same
command again; a failed trial is recorded with its error line and retried on the next run; the sweep goes on.

Written to DIR: ``sweep.yaml`` and ``base.yaml`` (copies; reusing DIR with a different base config is an
error), ``trials.json`` (every trial: id, params, status done|skipped|failed|interrupted|pending, metric,
main metrics, error, command, times; rewritten atomically after each trial), ``leaderboard.csv`` (full dotted
parameter names) and ``leaderboard.md`` (short names), sorted by the metric, failed trials last. The exit
status is 0 when every trial has metrics, 1 when some failed.

Environment of a trial: ``WANDB_MODE=offline`` unless the caller's environment sets ``WANDB_MODE``;
``WANDB_RUN_GROUP`` (sweep name) and ``WANDB_NAME`` (trial id) unless set; ``MANIPRED_SWEEP`` (sweep name),
``MANIPRED_TRIAL_ID`` and ``MANIPRED_TRIAL_DIR`` always, for loggers that want to tag runs.

Weights & Biases sweeps (spread over machines)
----------------------------------------------
``manipred sweep --to-wandb SWEEP.yaml --config BASE.yaml > wandb_sweep.yaml`` (or ``to_wandb_spec``) writes
the same sweep as a ``wandb sweep`` config: ``program``, ``method``, ``metric``, ``parameters`` (same dotted
names; lists -> ``values``, ``log_uniform`` -> ``log_uniform_values``) and a ``command``::

    [${env}, ${interpreter}, -m, manipred.apps.cli, sweep, --config, BASE.yaml, --trial, ${args_json_file}]

Then ``wandb sweep wandb_sweep.yaml`` once and ``wandb agent ENTITY/PROJECT/SWEEP_ID`` on each machine. The
agent writes the run's values to a JSON file; ``--trial FILE`` applies them exactly as a local trial does
(same merging, so types survive) and runs fit in-process in
``runs/sweeps/wandb-<WANDB_SWEEP_ID>/<trial_id>-<WANDB_RUN_ID>/`` (or ``--out``). ``to_wandb_spec(...,
direct=True)`` gives the plain ``manipred fit --config BASE.yaml ${args}`` form instead, which only suits
parameters that jsonargparse types itself (``${args}`` passes ``--key=value`` strings).

The package, one module per job: ``spec`` (SWEEP.yaml parsing), ``expand`` (trials and their ids),
``overlay`` (merging a trial's values into the base config), ``trial`` (one trial's record and metrics),
``runner`` (running the trials), ``leaderboard``, ``wandb_bridge`` (W&B sweeps) and ``cli``.
"""
from manipred.training.sweep.cli import main
from manipred.training.sweep.expand import expand, short_names, trial_id
from manipred.training.sweep.overlay import overlay
from manipred.training.sweep.runner import run_sweep
from manipred.training.sweep.spec import Param, SweepSpec, load_spec, parse_spec
from manipred.training.sweep.trial import Trial
from manipred.training.sweep.wandb_bridge import run_trial, to_wandb_spec

__all__ = ["Param", "SweepSpec", "Trial", "expand", "load_spec", "main", "overlay", "parse_spec", "run_sweep",
           "run_trial", "short_names", "to_wandb_spec", "trial_id"]
