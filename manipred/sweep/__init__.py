"""``manipred sweep``: hyperparameter sweeps as an Optuna study, one isolated ``manipred fit`` (or ``crossval``)
subprocess per trial, resumable, shareable by any number of workers on any number of machines, with a
leaderboard of the whole study.

Usage::

    manipred sweep --config BASE.yaml --sweep SWEEP.yaml [--out DIR] [--storage URL] [--workers N]
                   [--metric acc_video] [--mode max|min] [--crossval] [--dry-run] [--top 5] [--[no-]prepare]
                   [--trainer.max_epochs 5 --data.fold s02 ...]      # fit's options, passed to every trial
    manipred sweep --to-wandb SWEEP.yaml --config BASE.yaml [--crossval] [--out wandb_sweep.yaml]

SWEEP.yaml
----------
::

    name: quickstart-tpe             # optional: the study's name (default: the --out folder's name)
    description: hidden x lr         # optional, free text
    method: tpe                      # grid | random | tpe (Optuna's GridSampler, RandomSampler, TPESampler)
    n_trials: 16                     # the whole study's (every worker's) trials; grid: default and at most its size
    seed: 0                          # trial n's draw is reproducible from (seed, n) (default 0)
    metric: {name: acc_video, goal: maximize}   # optional; goal maximize | minimize
    pruner: median                   # optional: median | none, or {name: median, monitor: train/loss,
                                     #   n_startup_trials: 5, n_warmup_steps: 0}
    parameters:                      # dotted config keys, exactly as in BASE.yaml / on the fit command line
      model.init_args.encoder.hidden: [32, 64, 128]            # a list: the values to try
      model.init_args.optimizer.init_args.lr:                  # random/tpe: a distribution
        {distribution: log_uniform, min: 1.0e-4, max: 1.0e-2}
      trainer.max_epochs: 20                                   # a scalar (or {value: x}): fixed in every trial

A parameter is a list of values, ``{values: [...]}`` (categorical), ``{value: x}`` or a scalar (constant), or,
for ``random``/``tpe``, ``{distribution: uniform | log_uniform | int_uniform, min, max}`` (``log_uniform`` takes
min/max as the values themselves, both > 0; ``int_uniform`` includes both ends). Grid search takes the product
of every list; trial ``n`` below the grid's size is grid point ``n``. Random and TPE draw trial ``n`` from a
sampler seeded by ``(seed, n)``, so a study is reproducible whatever the number of workers, and raising
``n_trials`` keeps the earlier trials. To sweep a value that is itself a list, wrap it: ``{values: [[1, 2],
[3]]}``. Any other key, a missing ``parameters``, or a section other than the ones a fit config has -> one-line
``ConfigError``.

Before any trial (and with ``--dry-run``) the config of the first trial and of each other value of each
parameter is parsed with fit's own parser (nothing built): a misspelled key or a bad value is one line naming
the parameter, exit status 2.

Pruning: with ``pruner: median`` each trial's fit reports ``pruner.monitor`` (default ``train/loss``, logged
every epoch; negated when it goes the other way than the metric) after every training epoch to the study, and
stops training when the trial's value is worse than the median of the earlier trials at that epoch (after
``n_startup_trials`` trials and ``n_warmup_steps`` epochs). The trial is then tested as usual and listed as
``pruned`` (after the finished trials) with a ``pruned.json`` in its folder.

The study and its workers
-------------------------
The study lives in ``--storage`` (any Optuna storage URL: ``sqlite:///F``, ``postgresql://...``,
``mysql://...``, or ``journal:FILE`` for a journal file on a shared file system; default
``sqlite:///DIR/study.db``) under the sweep's ``name``. ``n_trials`` counts the whole study: every
``manipred sweep`` given the same ``--storage`` and sweep, on one machine or many, takes the next trial
number from it until ``n_trials`` trials are taken; no trial runs twice and each worker's leaderboard lists
every trial of the study. A storage that holds a study of that name with another SWEEP spec is an error.

How a trial runs
----------------
Each trial is a normal run directory ``DIR/trials/<trial_id>/`` (``<trial_id>`` = the study's trial number,
the swept values and a short hash of them, e.g. ``003-hidden=64-lr=0.001-3fa2c1``). The swept values are
merged into the base config and the touched top-level sections are written, whole, to
``<trial>/sweep_params.yaml`` (with the pruning callback appended to ``trainer.callbacks``); the trial then
runs as::

    python -m manipred.cli fit --config BASE.yaml --config <trial>/sweep_params.yaml \\
        --trainer.default_root_dir=<trial>
    python -m manipred.cli crossval --config BASE.yaml --config <trial>/sweep_params.yaml --out <trial>  # --crossval

(A second config file rather than ``--a.b.c=value`` flags: values keep their YAML types, lists and mappings
work, and a key inside a free-form mapping such as ``encoder: {name: lstm, hidden: 64}`` stays an int.)
Trials run ``--workers`` at a time (default 1; each gets ``OMP_NUM_THREADS = cpus // workers`` unless set);
with more than one worker ``manipred extract`` runs once first (``--no-prepare``: not; ``--prepare``: also
with one worker) so trials do not generate/track/cache the base config's data concurrently. A trial's
stdout/stderr go to ``<trial>/log.txt``.
Options of a fit config given to ``manipred sweep`` (``--trainer.max_epochs 5``,
``--model.init_args.encoder.hidden 32``, ``--data.fold s02``, ``--seed_everything=3``: any ``--<section>...``
option that ``fit`` accepts) are appended, as ``--key=value``, to every trial's command (and to the
``--to-wandb`` command), so they override both config files (on a crossval trial ``--data.fold F`` runs fold F
only). An option on a swept key, or ``--trainer.default_root_dir``, is a one-line error, and so is
reusing DIR with other options than its ``trials.json`` records.
A failed trial is recorded with its error line and the sweep goes on; an interrupted sweep (Ctrl-C, SIGTERM,
a killed worker on this machine) is resumed by running the same command again: each failed or interrupted
trial is run again once, in its place, with the same values.

Written to DIR: ``sweep.yaml`` and ``base.yaml`` (copies; reusing DIR with a different base config is an
error), ``study.db`` (the default storage), ``trials.json`` (every trial of the study: id, number, params,
status done|pruned|failed|interrupted|running, metric, main metrics, error, command, times; rewritten
atomically after each trial), ``leaderboard.csv`` (full dotted parameter names) and ``leaderboard.md`` (short
names), sorted by the metric, pruned trials next, failed trials last. The exit status is 0 when every trial
finished or was pruned, 1 when some failed.

Environment of a trial: ``WANDB_MODE=offline`` unless the caller's environment sets ``WANDB_MODE``;
``WANDB_RUN_GROUP`` (sweep name) and ``WANDB_NAME`` (trial id) unless set; ``MANIPRED_SWEEP`` (sweep name),
``MANIPRED_TRIAL_ID`` and ``MANIPRED_TRIAL_DIR`` always, for loggers that want to tag runs
(``MANIPRED_OPTUNA_STORAGE``/``_STUDY``/``_TRIAL`` for the pruning callback).

Weights & Biases sweeps (spread over machines)
----------------------------------------------
``manipred sweep --to-wandb SWEEP.yaml --config BASE.yaml > wandb_sweep.yaml`` (or ``to_wandb_spec``) writes
the same sweep as a ``wandb sweep`` config: ``program``, ``method`` (``tpe`` -> ``bayes``; no pruner), ``metric``, ``parameters`` (same dotted
names; lists -> ``values``, ``log_uniform`` -> ``log_uniform_values``) and a ``command``::

    [${env}, ${interpreter}, -m, manipred.cli, sweep, --config, BASE.yaml, --trial, ${args_json_file}]

Then ``wandb sweep wandb_sweep.yaml`` once and ``wandb agent ENTITY/PROJECT/SWEEP_ID`` on each machine. The
agent writes the run's values to a JSON file; ``--trial FILE`` applies them exactly as a local trial does
(same merging, so types survive) and runs fit in-process in
``runs/sweeps/wandb-<WANDB_SWEEP_ID>/<trial_id>-<WANDB_RUN_ID>/`` (or ``--out``). ``to_wandb_spec(...,
direct=True)`` gives the plain ``manipred fit --config BASE.yaml ${args}`` form instead, which only suits
parameters that jsonargparse types itself (``${args}`` passes ``--key=value`` strings).

The package, one module per job: ``spec`` (SWEEP.yaml parsing), ``check`` (every value through fit's parser),
``study`` (the Optuna storage, sampler and pruner), ``pruning`` (the Lightning callback), ``overlay`` (merging
a trial's values into the base config), ``trial`` (one trial's id, record and metrics), ``runner`` (asking,
running and telling trials), ``leaderboard``, ``wandb_bridge`` (W&B sweeps) and ``cli``.
"""
from manipred.sweep.cli import main
from manipred.sweep.overlay import overlay
from manipred.sweep.runner import run_sweep
from manipred.sweep.spec import Param, SweepSpec, load_spec, parse_spec
from manipred.sweep.trial import Trial, short_names, trial_id
from manipred.sweep.wandb_bridge import run_trial, to_wandb_spec

__all__ = ["Param", "SweepSpec", "Trial", "load_spec", "main", "overlay", "parse_spec", "run_sweep",
           "run_trial", "short_names", "to_wandb_spec", "trial_id"]
