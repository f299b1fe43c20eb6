"""SWEEP.yaml: its keys, the parameter forms (values, constants, distributions) and their checks; every
problem is a one-line ``ConfigError`` (format: :mod:`manipred.training.sweep`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from manipred.core.errors import ConfigError
from manipred.core.io import read_yaml

SPEC_KEYS = ("name", "description", "method", "n_trials", "seed", "metric", "pruner", "parameters")
PARAM_KEYS = ("distribution", "min", "max", "values", "value")
DISTRIBUTIONS = ("uniform", "log_uniform", "int_uniform", "categorical", "constant")
METHODS = ("grid", "random", "tpe")
PRUNER_KEYS = ("name", "monitor", "n_startup_trials", "n_warmup_steps")
SECTIONS = ("trainer", "data", "model", "eval", "decision", "tuning", "seed_everything", "ckpt_path", "optimizer", "lr_scheduler")
MAIN_METRICS = ("acc_frame", "acc_video", "force_mae", "auc_observed", "hm")
LOWER_IS_BETTER = ("mae", "rmse", "loss", "error", "earliness")
DEFAULT_METRIC = "acc_video"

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
    pruner: dict | None = None  # {name: median, monitor, n_startup_trials, n_warmup_steps}; None: no pruning
    raw: dict = field(default_factory=dict)
    source: str = "sweep spec"


def default_goal(metric: str) -> str:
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
    if n_trials is not None or method != "grid":
        if not isinstance(n_trials, int) or isinstance(n_trials, bool) or n_trials < 1:
            raise bad(f"n_trials must be an integer >= 1 (method: {method} needs it), got {n_trials!r}")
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
    if method == "grid":
        size = 1
        for p in params:
            size *= len(p.values)
        if n_trials is not None and n_trials > size:
            raise bad(f"n_trials ({n_trials}) is more than the grid's {size} combinations")
        n_trials = n_trials or size
    name = raw.get("name")
    if name is not None and (not isinstance(name, str) or not name):
        raise bad(f"name must be a non-empty string (the study's name), got {name!r}")
    return SweepSpec(method=method, params=params, n_trials=n_trials, seed=seed, metric=metric,
                     goal=goal or default_goal(metric), name=name, description=raw.get("description"),
                     pruner=_parse_pruner(raw.get("pruner"), bad), raw=raw, source=source)


def _parse_pruner(v: Any, bad) -> dict | None:
    """``pruner: median | none`` or ``{name: median, monitor: train/loss, n_startup_trials: 5,
    n_warmup_steps: 0}``: the median rule on a value Lightning logs every epoch (default ``train/loss``)."""
    if v is None or v == "none":
        return None
    if isinstance(v, str):
        v = {"name": v}
    if not isinstance(v, dict):
        raise bad(f"pruner must be median, none or a mapping {{name, monitor, ...}}, got {v!r}")
    unknown = [k for k in v if k not in PRUNER_KEYS]
    if unknown:
        raise bad(f"pruner: unknown key(s) {unknown} (allowed: {', '.join(PRUNER_KEYS)})")
    if v.get("name", "median") not in ("median", "none"):
        raise bad(f"pruner.name must be median or none, got {v.get('name')!r}")
    if v.get("name") == "none":
        return None
    out = {"name": "median", "monitor": v.get("monitor", "train/loss"),
           "n_startup_trials": v.get("n_startup_trials", 5), "n_warmup_steps": v.get("n_warmup_steps", 0)}
    if not isinstance(out["monitor"], str) or not out["monitor"]:
        raise bad(f"pruner.monitor must be a metric logged every epoch such as train/loss, got {out['monitor']!r}")
    for k in ("n_startup_trials", "n_warmup_steps"):
        if not isinstance(out[k], int) or isinstance(out[k], bool) or out[k] < 0:
            raise bad(f"pruner.{k} must be an integer >= 0, got {out[k]!r}")
    return out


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
                  f"(use method: random or tpe)")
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
    raw = read_yaml(path)
    return parse_spec(raw, str(path))
