"""``manipred sweep``: offline-first hyperparameter sweeps, one isolated ``manipred fit`` (or ``crossval``)
subprocess per trial, resumable, with a leaderboard at the end.

Usage::

    manipred sweep --config BASE.yaml --sweep SWEEP.yaml [--out DIR] [--workers N]
                   [--metric acc_video] [--mode max|min] [--crossval] [--dry-run] [--top 5] [--no-prepare]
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

    python -m manipred.cli fit --config BASE.yaml --config <trial>/sweep_params.yaml \\
        --trainer.default_root_dir=<trial>
    python -m manipred.cli crossval --config BASE.yaml --config <trial>/sweep_params.yaml --out <trial>  # --crossval

(A second config file rather than ``--a.b.c=value`` flags: values keep their YAML types, lists and mappings
work, and a key inside a free-form mapping such as ``encoder: {name: lstm, hidden: 64}`` stays an int.)
Trials run ``--workers`` at a time (default 1; each gets ``OMP_NUM_THREADS = cpus // workers`` unless set);
with more than one worker ``manipred extract`` runs once first (``--no-prepare``: not) so trials do not
generate/track/cache the base config's data concurrently. A trial's stdout/stderr go to ``<trial>/log.txt``
(appended, one header per attempt).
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

    [${env}, ${interpreter}, -m, manipred.cli, sweep, --config, BASE.yaml, --trial, ${args_json_file}]

Then ``wandb sweep wandb_sweep.yaml`` once and ``wandb agent ENTITY/PROJECT/SWEEP_ID`` on each machine. The
agent writes the run's values to a JSON file; ``--trial FILE`` applies them exactly as a local trial does
(same merging, so types survive) and runs fit in-process in
``runs/sweeps/wandb-<WANDB_SWEEP_ID>/<trial_id>-<WANDB_RUN_ID>/`` (or ``--out``). ``to_wandb_spec(...,
direct=True)`` gives the plain ``manipred fit --config BASE.yaml ${args}`` form instead, which only suits
parameters that jsonargparse types itself (``${args}`` passes ``--key=value`` strings).
"""
from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import random
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from copy import deepcopy
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Optional

import yaml

from manipred.errors import ConfigError
from manipred.io import write_json, write_text

SPEC_KEYS = ("name", "description", "method", "n_trials", "seed", "metric", "parameters")
PARAM_KEYS = ("distribution", "min", "max", "values", "value")
DISTRIBUTIONS = ("uniform", "log_uniform", "int_uniform", "categorical", "constant")
METHODS = ("grid", "random")
SECTIONS = ("trainer", "data", "model", "eval", "decision", "tuning", "seed_everything", "ckpt_path", "optimizer", "lr_scheduler")
MAIN_METRICS = ("acc_frame", "acc_video", "force_mae", "auc_observed", "hm")
LOWER_IS_BETTER = ("mae", "rmse", "loss", "error", "earliness")
DEFAULT_METRIC = "acc_video"


# ------------------------------------------------------------------------------------------------ the spec

@dataclass
class Param:
    key: str
    kind: str  # "values" | "constant" | "uniform" | "log_uniform" | "int_uniform"
    values: list = field(default_factory=list)
    low: float | int | None = None
    high: float | int | None = None

    @property
    def varies(self) -> bool:
        return self.kind != "constant" and not (self.kind == "values" and len(self.values) == 1)


@dataclass
class SweepSpec:
    method: str
    params: list[Param]
    n_trials: int | None = None
    seed: int = 0
    metric: str = DEFAULT_METRIC
    goal: str = "maximize"
    name: str | None = None
    description: str | None = None
    raw: dict = field(default_factory=dict)
    source: str = "sweep spec"


def _default_goal(metric: str) -> str:
    return "minimize" if any(w in metric for w in LOWER_IS_BETTER) else "maximize"


def parse_spec(raw: Any, source: str = "sweep spec") -> SweepSpec:
    """Check a SWEEP.yaml mapping (see the module docstring); every problem is a one-line ``ConfigError``."""
    def bad(msg: str) -> ConfigError:
        return ConfigError(f"{source}: {msg}")

    if not isinstance(raw, dict):
        raise bad(f"must be a mapping, got {type(raw).__name__}")
    unknown = [k for k in raw if k not in SPEC_KEYS]
    if unknown:
        raise bad(f"unknown key(s) {unknown} (allowed: {', '.join(SPEC_KEYS)})")
    method = raw.get("method", "grid")
    if method not in METHODS:
        raise bad(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    n_trials = raw.get("n_trials")
    if method == "random":
        if not isinstance(n_trials, int) or isinstance(n_trials, bool) or n_trials < 1:
            raise bad(f"method: random needs n_trials, an integer >= 1 (got {n_trials!r})")
    elif n_trials is not None:
        raise bad("n_trials is for method: random (grid search runs every combination)")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise bad(f"seed must be an integer, got {seed!r}")
    metric, goal = DEFAULT_METRIC, None
    m = raw.get("metric")
    if m is not None:
        if isinstance(m, str):
            m = {"name": m}
        if not isinstance(m, dict):
            raise bad(f"metric must be a mapping {{name, goal}}, got {m!r}")
        extra = [k for k in m if k not in ("name", "goal")]
        if extra:
            raise bad(f"metric: unknown key(s) {extra} (allowed: name, goal)")
        metric = m.get("name", DEFAULT_METRIC)
        if not isinstance(metric, str) or not metric:
            raise bad(f"metric.name must be a metric name such as acc_video, got {metric!r}")
        goal = m.get("goal")
        if goal is not None and goal not in ("maximize", "minimize"):
            raise bad(f"metric.goal must be maximize or minimize, got {goal!r}")
    params_raw = raw.get("parameters")
    if not isinstance(params_raw, dict) or not params_raw:
        raise bad("parameters must be a non-empty mapping of dotted config keys to values or distributions")
    params = [_parse_param(str(k), v, method, bad) for k, v in params_raw.items()]
    return SweepSpec(method=method, params=params, n_trials=n_trials, seed=seed, metric=metric,
                     goal=goal or _default_goal(metric), name=raw.get("name"), description=raw.get("description"),
                     raw=raw, source=source)


def _parse_param(key: str, v: Any, method: str, bad) -> Param:
    parts = key.split(".")
    if not all(parts):
        raise bad(f"parameters: {key!r} is not a dotted config key such as model.init_args.encoder.hidden")
    if parts[0] not in SECTIONS:
        raise bad(f"parameters.{key}: {parts[0]!r} is not a config section (sections: {', '.join(SECTIONS)})")
    if parts[0] == "trainer" and parts[1:] == ["default_root_dir"]:
        raise bad(f"parameters.{key}: the sweep sets each trial's run directory itself")
    if isinstance(v, list):
        if not v:
            raise bad(f"parameters.{key}: empty list of values")
        return Param(key, "values", list(v))
    if not isinstance(v, dict):
        return Param(key, "constant", [v])
    unknown = [k for k in v if k not in PARAM_KEYS]
    if unknown:
        raise bad(f"parameters.{key}: unknown key(s) {unknown} (allowed: {', '.join(PARAM_KEYS)}; "
                  f"a mapping value must be wrapped: {{value: {{...}}}})")
    dist = v.get("distribution")
    if dist is not None and dist not in DISTRIBUTIONS:
        raise bad(f"parameters.{key}: unknown distribution {dist!r} (supported: {', '.join(DISTRIBUTIONS)})")
    if "value" in v:
        if set(v) - {"value", "distribution"} or dist not in (None, "constant"):
            raise bad(f"parameters.{key}: 'value' (a constant) goes alone")
        return Param(key, "constant", [v["value"]])
    if "values" in v:
        if set(v) - {"values", "distribution"} or dist not in (None, "categorical"):
            raise bad(f"parameters.{key}: 'values' goes alone (or with distribution: categorical)")
        if not isinstance(v["values"], list) or not v["values"]:
            raise bad(f"parameters.{key}: values must be a non-empty list, got {v['values']!r}")
        return Param(key, "values", list(v["values"]))
    if dist in (None, "categorical", "constant"):
        raise bad(f"parameters.{key}: give a list of values, {{values: [...]}}, {{value: x}} or "
                  f"{{distribution: uniform|log_uniform|int_uniform, min, max}}")
    if method == "grid":
        raise bad(f"parameters.{key}: grid search needs a list of values, not a {dist} distribution "
                  f"(use method: random)")
    if set(v) != {"distribution", "min", "max"}:
        raise bad(f"parameters.{key}: distribution {dist} needs exactly min and max")
    lo, hi = v["min"], v["max"]
    num = (int,) if dist == "int_uniform" else (int, float)
    if not all(isinstance(x, num) and not isinstance(x, bool) for x in (lo, hi)):
        kind = "integers" if dist == "int_uniform" else "numbers"
        raise bad(f"parameters.{key}: min and max must be {kind}, got {lo!r}, {hi!r}")
    if not lo <= hi:
        raise bad(f"parameters.{key}: min ({lo}) must be <= max ({hi})")
    if dist == "log_uniform" and lo <= 0:
        raise bad(f"parameters.{key}: log_uniform needs min > 0 (min and max are the values, not their logs)")
    return Param(key, dist, low=lo, high=hi)


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    return parse_spec(raw, str(path))


# ------------------------------------------------------------------------------------------------ trials

def _round(x: float) -> float:
    return float(f"{x:.4g}")


def _sample(p: Param, rng: random.Random) -> Any:
    if p.kind == "constant":
        return p.values[0]
    if p.kind == "values":
        return deepcopy(rng.choice(p.values))
    if p.kind == "uniform":
        return _round(rng.uniform(p.low, p.high))
    if p.kind == "log_uniform":
        return _round(math.exp(rng.uniform(math.log(p.low), math.log(p.high))))
    if p.kind == "int_uniform":
        return rng.randint(int(p.low), int(p.high))
    raise AssertionError(p.kind)


def expand(spec: SweepSpec) -> list[dict]:
    """The trials' parameter dicts (dotted key -> value), in order, duplicates removed."""
    if spec.method == "grid":
        combos = [dict(zip([p.key for p in spec.params], vals))
                  for vals in itertools.product(*[p.values for p in spec.params])]
    else:
        rng = random.Random(spec.seed)
        combos = [{p.key: _sample(p, rng) for p in spec.params} for _ in range(spec.n_trials)]
    seen, out = set(), []
    for c in combos:
        h = _hash(c)
        if h not in seen:
            seen.add(h)
            out.append(deepcopy(c))
    return out


def _hash(params: dict) -> str:
    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:6]


def short_names(keys: list[str]) -> dict[str, str]:
    """The shortest unique dotted suffix of each key, ``init_args`` left out (``...optimizer.init_args.lr`` -> lr)."""
    parts = {k: [p for p in k.split(".") if p != "init_args"] or k.split(".") for k in keys}
    n = {k: 1 for k in keys}
    while True:
        names = {k: ".".join(parts[k][-n[k]:]) for k in keys}
        clash = [k for k in keys if list(names.values()).count(names[k]) > 1 and n[k] < len(parts[k])]
        if not clash:
            return names
        for k in clash:
            n[k] += 1


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return ",".join(_fmt(x) for x in v)
    if isinstance(v, dict):
        return ",".join(f"{k}:{_fmt(x)}" for k, x in v.items())
    return str(v)


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=,+" else "_" for c in text)


def trial_id(params: dict, shown: dict[str, str]) -> str:
    """``name=value-...-<hash>``: readable from the keys in ``shown`` (key -> short name), unique by the hash."""
    readable = _safe("-".join(f"{shown[k]}={_fmt(v)}" for k, v in params.items() if k in shown))[:80]
    return f"{readable}-{_hash(params)}" if readable else f"t-{_hash(params)}"


# ------------------------------------------------------------------------------------------------ config merging

def _load_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping, got {type(data).__name__}")
    return data


def overlay(base: dict, params: dict) -> dict:
    """The top-level sections of ``base`` that ``params`` touch, whole, with the dotted values set in them.

    Loaded as a second ``--config`` after the base, they give exactly the base with those values replaced
    (whole sections, because a free-form mapping such as ``encoder: {...}`` is replaced, not merged). A
    registry shorthand met on the way (``encoder: lstm``) is expanded to ``{name: lstm}``.
    """
    out: dict = {}
    for key, value in params.items():
        parts = key.split(".")
        top = parts[0]
        if top not in out:
            out[top] = deepcopy(base.get(top)) if top in base else ({} if len(parts) > 1 else None)
        if len(parts) == 1:
            out[top] = deepcopy(value)
            continue
        node = out[top]
        if node is None:
            node = out[top] = {}
        if not isinstance(node, dict):
            raise ConfigError(f"parameters.{key}: the base config's {top} is {node!r}, not a mapping")
        for i, p in enumerate(parts[1:-1], 1):
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            elif isinstance(nxt, str):
                nxt = node[p] = {"name": nxt}
            elif not isinstance(nxt, dict):
                raise ConfigError(f"parameters.{key}: the base config's {'.'.join(parts[:i + 1])} is {nxt!r}, "
                                  f"not a mapping (sweep that key itself)")
            node = nxt
        node[parts[-1]] = deepcopy(value)
    return out


# ------------------------------------------------------------------------------------------------ running

@dataclass
class Trial:
    id: str
    params: dict
    dir: Path
    status: str = "pending"
    metric: float | None = None
    metrics: dict = field(default_factory=dict)
    error: str | None = None
    command: list[str] = field(default_factory=list)
    started: str | None = None
    finished: str | None = None
    seconds: float | None = None
    returncode: int | None = None

    def record(self) -> dict:
        return {"id": self.id, "status": self.status, "params": self.params, "metric": self.metric,
                "metrics": self.metrics, "error": self.error, "dir": str(self.dir), "command": self.command,
                "started": self.started, "finished": self.finished, "seconds": self.seconds,
                "returncode": self.returncode}


def _now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def _get(d: dict, dotted: str) -> Any:
    for p in dotted.split("."):
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _read_metrics(trial: Trial, metric: str) -> bool:
    path = trial.dir / "metrics.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if not isinstance(m, dict):
        m = {}
    trial.metrics = {k: m[k] for k in (*MAIN_METRICS, metric) if _num(m.get(k)) is not None}
    trial.metric = _num(_get(m, metric))
    if trial.metric is not None:
        trial.metrics[metric] = trial.metric
    std = _num(_get(m["std"], metric)) if isinstance(m.get("std"), dict) else None
    if std is not None:  # a crossval run: the spread over folds
        trial.metrics[f"{metric}_std"] = std
    return True


def _error_line(log: Path, start: int) -> str:
    try:
        with open(log, "rb") as f:
            f.seek(start)
            text = f.read().decode(errors="replace")
    except OSError:
        return "no log"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln for ln in lines if ln.startswith("manipred: error:")]
    if errs:
        return errs[-1][len("manipred: error:"):].strip()
    return lines[-1] if lines else "exited without output"


class _Runner:
    """Runs trial subprocesses; remembers them so an interrupt can stop them all."""

    def __init__(self) -> None:
        self.procs: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = False

    def run(self, trial: Trial, env: dict, metric: str) -> Trial:
        trial.dir.mkdir(parents=True, exist_ok=True)
        log = trial.dir / "log.txt"
        trial.started, t0 = _now(), time.monotonic()
        with open(log, "ab") as f:
            start = f.tell()
            f.write(f"=== {trial.started} {shlex.join(trial.command)}\n".encode())
            f.flush()
            with self.lock:
                if self.stopping:
                    trial.status = "interrupted"
                    return trial
                p = subprocess.Popen(trial.command, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env)
                self.procs.add(p)
            try:
                rc = p.wait()
            finally:
                with self.lock:
                    self.procs.discard(p)
        trial.finished, trial.seconds, trial.returncode = _now(), round(time.monotonic() - t0, 1), rc
        if rc == 0 and _read_metrics(trial, metric):
            trial.status, trial.error = "done", None
        elif self.stopping:
            trial.status, trial.error = "interrupted", "interrupted"
        else:
            trial.status = "failed"
            trial.error = _error_line(log, start) if rc != 0 else "finished without metrics.json"
        return trial

    def stop(self) -> None:
        with self.lock:
            self.stopping = True
            procs = list(self.procs)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _trial_env(sweep_name: str, trial: Trial, workers: int) -> dict:
    env = dict(os.environ)
    env.setdefault("WANDB_MODE", "offline")
    env.setdefault("WANDB_RUN_GROUP", sweep_name)
    env.setdefault("WANDB_NAME", trial.id)
    env["MANIPRED_SWEEP"] = sweep_name
    env["MANIPRED_TRIAL_ID"] = trial.id
    env["MANIPRED_TRIAL_DIR"] = str(trial.dir)
    if workers > 1 and "OMP_NUM_THREADS" not in env:
        env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _command(base: Path, params_file: Path, trial_dir: Path, crossval: bool) -> list[str]:
    cmd = [sys.executable, "-m", "manipred.cli"]
    if crossval:
        return [*cmd, "crossval", "--config", str(base), "--config", str(params_file), "--out", str(trial_dir)]
    return [*cmd, "fit", "--config", str(base), "--config", str(params_file),
            f"--trainer.default_root_dir={trial_dir}"]


def _write_params(path: Path, base_cfg: dict, params: dict) -> None:
    write_text(path, "# written by manipred sweep: the swept values merged into the base config's sections\n"
               + yaml.safe_dump(overlay(base_cfg, params), sort_keys=False))


# ------------------------------------------------------------------------------------------------ leaderboard

def _sorted(trials: list[Trial], goal: str) -> list[Trial]:
    sign = -1.0 if goal == "maximize" else 1.0
    ok = [t for t in trials if t.status in ("done", "skipped")]
    rest = [t for t in trials if t.status not in ("done", "skipped")]
    ok.sort(key=lambda t: (t.metric is None, sign * t.metric if t.metric is not None else 0.0))
    return ok + rest


def _metric_columns(trials: list[Trial], metric: str) -> list[str]:
    cols = [k for k in MAIN_METRICS if k != "force_mae" or any("force_mae" in t.metrics for t in trials)]
    cols = cols if metric in cols else [metric, *cols]
    if any(f"{metric}_std" in t.metrics for t in trials):
        cols.insert(cols.index(metric) + 1, f"{metric}_std")
    return cols


def leaderboard(trials: list[Trial], keys: list[str], metric: str, goal: str) -> tuple[str, str, list[str]]:
    """(csv text, markdown text, markdown lines of the table) -- sorted by ``metric``, failed trials last."""
    rows = _sorted(trials, goal)
    mcols = _metric_columns(trials, metric)
    names = short_names(keys) if keys else {}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", *keys, *mcols, "status", "error"])
    for i, t in enumerate(rows, 1):
        w.writerow([i, t.id, *[json.dumps(t.params.get(k)) if isinstance(t.params.get(k), (list, dict))
                               else t.params.get(k) for k in keys],
                    *["" if t.metrics.get(c) is None else t.metrics[c] for c in mcols], t.status, t.error or ""])
    head = ["rank", "trial", *[names[k] for k in keys], *[f"**{c}**" if c == metric else c for c in mcols], "status"]
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, t in enumerate(rows, 1):
        cells = [str(i), f"`{t.id}`", *[_fmt(t.params.get(k)).replace("|", "\\|") for k in keys],
                 *["" if t.metrics.get(c) is None else f"{t.metrics[c]:.3f}" for c in mcols],
                 t.status if not t.error else f"{t.status}: {t.error}".replace("|", "\\|")]
        table.append("| " + " | ".join(cells) + " |")
    return buf.getvalue(), "\n".join(table) + "\n", table


# ------------------------------------------------------------------------------------------------ the sweep

def run_sweep(base: str | Path, sweep: str | Path, out: str | Path | None = None, workers: int = 1,
              metric: str | None = None, mode: str | None = None, crossval: bool = False,
              dry_run: bool = False, top: int = 5, prepare: bool | None = None) -> list[Trial]:
    base, sweep = Path(base), Path(sweep)
    spec = load_spec(sweep)
    base_cfg = _load_yaml(base)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    metric = metric or spec.metric
    goal = {"max": "maximize", "min": "minimize", None: None}[mode] or (
        spec.goal if metric == spec.metric else _default_goal(metric))
    out = Path(out) if out else Path("runs") / "sweeps" / sweep.stem
    name = spec.name or out.resolve().name
    combos = expand(spec)
    keys = [p.key for p in spec.params if p.varies]
    shown = short_names(keys)
    trials = []
    for params in combos:
        overlay(base_cfg, params)  # a key that cannot be set is a spec error: report it before running anything
        tid = trial_id(params, shown)
        tdir = out / "trials" / tid
        t = Trial(tid, params, tdir)
        t.command = _command(base, tdir / "sweep_params.yaml", tdir, crossval)
        trials.append(t)
    if len(combos) < (spec.n_trials or 0):
        print(f"note: {spec.n_trials - len(combos)} repeated draw(s) dropped: {len(combos)} distinct trials")

    if dry_run:
        print(f"sweep {name}: {spec.method}, {len(trials)} trial(s), metric {metric} ({goal}) -> {out}")
        for i, t in enumerate(trials, 1):
            state = "done before" if (t.dir / "metrics.json").is_file() else "to run"
            print(f"[{i}/{len(trials)}] {t.id} ({state}): {shlex.join(t.command)}")
            print(f"    sweep_params.yaml: {json.dumps(overlay(base_cfg, t.params), default=str)}")
        return trials

    _claim_dir(out, base, base_cfg, sweep)
    previous = _previous(out)
    todo = []
    for t in trials:
        if _read_metrics(t, metric):
            t.status = "skipped"
            old = previous.get(t.id, {})
            t.started, t.finished, t.seconds = old.get("started"), old.get("finished"), old.get("seconds")
        else:
            todo.append(t)
    state = {"name": name, "method": spec.method, "metric": metric, "goal": goal, "base": str(base),
             "sweep": str(sweep), "crossval": crossval, "workers": workers}

    def save() -> None:
        write_json(out / "trials.json", {"sweep": state, "trials": [t.record() for t in trials]})

    n, done = len(trials), 0
    print(f"sweep {name}: {spec.method}, {n} trial(s) ({n - len(todo)} done before), {workers} worker(s), "
          f"metric {metric} ({goal}) -> {out}")
    for t in trials:
        if t.status == "skipped":
            done += 1
            print(f"[{done}/{n}] {t.id}: done before, skipped{_metric_text(t, metric)}")
    save()
    runner = _Runner()
    old_term = _on_sigterm()
    try:
        if todo and (prepare if prepare is not None else workers > 1 and len(todo) > 1):
            _prepare(base, out, crossval)
        for t in todo:
            _write_params(t.dir / "sweep_params.yaml", base_cfg, t.params)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(runner.run, t, _trial_env(name, t, workers), metric) for t in todo]
            try:
                for fut in as_completed(futures):
                    t = fut.result()
                    done += 1
                    if t.status == "done":
                        print(f"[{done}/{n}] {t.id}: done in {t.seconds:.0f}s{_metric_text(t, metric)}", flush=True)
                    else:
                        print(f"[{done}/{n}] {t.id}: {t.status}: {t.error} (log: {t.dir / 'log.txt'})", flush=True)
                    save()
            except BaseException:
                runner.stop()
                for f in futures:
                    f.cancel()
                raise
    except BaseException:
        for t in todo:
            if t.status == "pending":
                t.status = "interrupted"
        save()
        _write_leaderboard(out, trials, keys, metric, goal)
        raise
    finally:
        _restore_sigterm(old_term)
    save()
    table = _write_leaderboard(out, trials, keys, metric, goal)
    failed = [t for t in trials if t.status not in ("done", "skipped")]
    print(f"leaderboard ({metric}, {goal}): {out / 'leaderboard.md'}")
    print("\n".join(table[:2 + max(0, top)]))
    if failed:
        print(f"{len(failed)} of {n} trial(s) failed: see {out / 'trials.json'}")
    return trials


def _metric_text(t: Trial, metric: str) -> str:
    shown = [f"{k}={t.metrics[k]:.3f}" for k in dict.fromkeys([metric, *MAIN_METRICS]) if k in t.metrics]
    return (" " + " ".join(shown)) if shown else f" ({metric} not in metrics.json)"


def _write_leaderboard(out: Path, trials: list[Trial], keys: list[str], metric: str, goal: str) -> list[str]:
    csv_text, md, table = leaderboard(trials, keys, metric, goal)
    write_text(out / "leaderboard.csv", csv_text)
    write_text(out / "leaderboard.md", f"# Sweep {out.name}: {metric} ({goal})\n\n{md}")
    return table


def _claim_dir(out: Path, base: Path, base_cfg: dict, sweep: Path) -> None:
    saved = out / "base.yaml"
    if saved.is_file():
        try:
            before = yaml.safe_load(saved.read_text())
        except yaml.YAMLError:
            before = None
        if before != base_cfg:
            raise ConfigError(f"{out}: swept before with a different base config ({saved}); "
                              f"use another --out or remove {saved} to reuse the trials anyway")
    out.mkdir(parents=True, exist_ok=True)
    write_text(saved, base.read_text())
    write_text(out / "sweep.yaml", sweep.read_text())


def _previous(out: Path) -> dict:
    try:
        data = json.loads((out / "trials.json").read_text())
        return {t["id"]: t for t in data.get("trials", []) if isinstance(t, dict) and "id" in t}
    except (OSError, json.JSONDecodeError, AttributeError, TypeError):
        return {}


def _prepare(base: Path, out: Path, crossval: bool) -> None:
    """Generate/track/cache the base config's data once, so parallel trials do not all do it at the same time."""
    log = out / "prepare.log"
    with open(log, "ab") as f:
        f.write(f"=== {_now()} extract --config {base}\n".encode())
        f.flush()
        rc = subprocess.call([sys.executable, "-m", "manipred.cli", "extract", "--config", str(base)],
                             stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    if rc != 0:
        print(f"note: preparing the data once failed (see {log}); each trial prepares its own")


def _on_sigterm():
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return None


def _restore_sigterm(old) -> None:
    if old is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, old)


# ------------------------------------------------------------------------------------------------ W&B

def _wandb_param(p: Param) -> dict:
    if p.kind == "constant":
        return {"value": p.values[0]}
    if p.kind == "values":
        return {"values": p.values}
    dist = "log_uniform_values" if p.kind == "log_uniform" else p.kind
    return {"distribution": dist, "min": p.low, "max": p.high}


def to_wandb_spec(spec: SweepSpec | dict, base_config: str = "BASE.yaml", crossval: bool = False,
                  direct: bool = False) -> dict:
    """Our SWEEP spec as a ``wandb sweep`` config (see the module docstring)."""
    if isinstance(spec, dict):
        spec = parse_spec(spec)
    out: dict[str, Any] = {}
    if spec.name:
        out["name"] = spec.name
    if spec.description:
        out["description"] = spec.description
    out["program"] = "manipred/cli.py"
    out["method"] = spec.method
    out["metric"] = {"name": spec.metric, "goal": spec.goal}
    out["parameters"] = {p.key: _wandb_param(p) for p in spec.params}
    head = ["${env}", "${interpreter}", "-m", "manipred.cli"]
    if direct:
        sub = ["crossval", "--config", str(base_config)] if crossval else ["fit", "--config", str(base_config)]
        out["command"] = [*head, *sub, "${args}"]
    else:
        out["command"] = [*head, "sweep", "--config", str(base_config), *(["--crossval"] if crossval else []),
                          "--trial", "${args_json_file}"]
    return out


def run_trial(base: str | Path, params_file: str | Path, out: str | Path | None = None, crossval: bool = False) -> int:
    """One trial from a JSON file of dotted key -> value (what ``wandb agent`` writes for ``${args_json_file}``),
    merged like a local trial and run in this process."""
    from manipred.cli import main as cli_main

    base, params_file = Path(base), Path(params_file)
    try:
        params = json.loads(params_file.read_text())
    except OSError as e:
        raise ConfigError(f"{params_file}: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{params_file}: not valid JSON ({e})") from None
    if not isinstance(params, dict):
        raise ConfigError(f"{params_file}: must be a JSON object of dotted config keys to values")
    base_cfg = _load_yaml(base)
    if out is None:
        tid = trial_id(params, short_names(list(params)))
        run_id = os.environ.get("WANDB_RUN_ID")
        out = Path("runs") / "sweeps" / f"wandb-{os.environ.get('WANDB_SWEEP_ID', 'local')}" / (
            f"{tid}-{run_id}" if run_id else tid)
    out = Path(out)
    _write_params(out / "sweep_params.yaml", base_cfg, params)
    cmd = _command(base, out / "sweep_params.yaml", out, crossval)[3:]
    print(f"trial {out}: manipred {shlex.join(cmd)}", flush=True)
    return cli_main(cmd)


# ------------------------------------------------------------------------------------------------ command line

def main(argv: list[str]) -> int:
    from jsonargparse import ArgumentParser

    p = ArgumentParser(prog="manipred sweep", exit_on_error=False,
                       description="Run a grid/random sweep of fit (or crossval) trials over a base config, "
                                   "resumable, with a leaderboard. SWEEP.yaml format: see manipred/sweep.py.")
    p.add_argument("--config", type=Optional[str], default=None, help="the base fit config (BASE.yaml)")
    p.add_argument("--sweep", type=Optional[str], default=None, help="the sweep spec (SWEEP.yaml)")
    p.add_argument("--out", type=Optional[str], default=None,
                   help="sweep folder (default runs/sweeps/<sweep file name>); with --to-wandb: a file to write")
    p.add_argument("--workers", type=int, default=1, help="trials run at the same time")
    p.add_argument("--metric", type=Optional[str], default=None, help="sort by this metrics.json key "
                   "(default: the spec's metric, else acc_video)")
    p.add_argument("--mode", type=Optional[str], default=None,
                   help="max or min (default: the spec's goal, else min for *mae/*rmse/earliness, max otherwise)")
    p.add_argument("--crossval", action="store_true", help="each trial is a crossval over every fold")
    p.add_argument("--dry-run", "--dry_run", dest="dry_run", action="store_true",
                   help="print the trials and their commands, run nothing")
    p.add_argument("--no-prepare", "--no_prepare", dest="no_prepare", action="store_true",
                   help="with --workers > 1, do not run `manipred extract` on the base config first")
    p.add_argument("--top", type=int, default=5, help="leaderboard rows printed at the end")
    p.add_argument("--to-wandb", "--to_wandb", dest="to_wandb", type=Optional[str], default=None,
                   help="print SWEEP.yaml converted to a `wandb sweep` config (needs --config for its command)")
    p.add_argument("--trial", type=Optional[str], default=None,
                   help="run one trial from a JSON file of dotted key -> value (what wandb agent passes)")
    a = p.parse_args(argv)
    if a.mode not in (None, "max", "min"):
        raise ConfigError(f"--mode must be max or min, got {a.mode!r}")
    if a.to_wandb:
        if not a.config:
            raise ConfigError("--to-wandb needs --config BASE.yaml (the base config the wandb command runs)")
        text = yaml.safe_dump(to_wandb_spec(load_spec(a.to_wandb), a.config, a.crossval), sort_keys=False)
        if a.out:
            write_text(a.out, text)
            print(f"wrote {a.out}; next: wandb sweep {a.out} && wandb agent ENTITY/PROJECT/SWEEP_ID")
        else:
            print(text, end="")
        return 0
    if not a.config:
        raise ConfigError("manipred sweep needs --config BASE.yaml (and --sweep SWEEP.yaml)")
    if a.trial:
        return run_trial(a.config, a.trial, a.out, a.crossval)
    if not a.sweep:
        raise ConfigError("manipred sweep needs --sweep SWEEP.yaml (the parameters to sweep; see manipred/sweep.py)")
    trials = run_sweep(a.config, a.sweep, a.out, workers=a.workers, metric=a.metric, mode=a.mode,
                       crossval=a.crossval, dry_run=a.dry_run, top=a.top,
                       prepare=False if a.no_prepare else None)
    return 0 if a.dry_run or all(t.status in ("done", "skipped") for t in trials) else 1


def _standalone(argv: list[str]) -> int:
    """``python -m manipred.sweep ...``: the same as ``manipred sweep ...`` (one-line errors, exit 2)."""
    from manipred.cli import _user_error

    try:
        return main(argv)
    except KeyboardInterrupt:
        print("manipred: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001
        user = _user_error(e)
        if user is None or os.environ.get("MANIPRED_DEBUG") == "1":
            raise
        print(f"manipred: error: {user}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(_standalone(sys.argv[1:]))
