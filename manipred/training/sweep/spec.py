"""SWEEP.yaml (format: docs/SWEEPS.md): each problem is one ``ConfigError`` line naming the file and the key."""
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
SECTIONS = ("trainer", "data", "model", "eval", "decision", "tuning", "seed_everything", "ckpt_path", "optimizer",
            "lr_scheduler")
MAIN_METRICS = ("acc_frame", "acc_video", "force_mae", "auc_observed", "hm")
LOWER_IS_BETTER = ("mae", "rmse", "loss", "error", "earliness")


@dataclass
class Param:
    key: str
    kind: str  # values | constant | uniform | log_uniform | int_uniform
    values: list = field(default_factory=list)  # a constant's one value; none for a distribution
    low: float | int | None = None
    high: float | int | None = None

    @property
    def varies(self) -> bool:
        return len(self.values) != 1


@dataclass
class SweepSpec:
    method: str
    params: list[Param]
    n_trials: int
    seed: int = 0
    metric: str = "acc_video"
    goal: str = "maximize"
    name: str | None = None
    description: str | None = None
    pruner: dict | None = None  # {name: median, monitor, n_startup_trials, n_warmup_steps}; None: no pruning
    raw: dict = field(default_factory=dict)
    source: str = "sweep spec"


def default_goal(metric: str) -> str:
    return "minimize" if any(w in metric for w in LOWER_IS_BETTER) else "maximize"


def _is_int(v: Any, low: int | None = None) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and (low is None or v >= low)


def _known(mapping: dict, allowed: tuple, where: str, bad, hint: str = "") -> None:
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise bad(f"{where}unknown key(s) {unknown} (allowed: {', '.join(allowed)}{hint})")


def parse_spec(raw: Any, source: str = "sweep spec") -> SweepSpec:
    def bad(msg: str) -> ConfigError:
        return ConfigError(f"{source}: {msg}")

    if not isinstance(raw, dict):
        raise bad(f"must be a mapping, got {type(raw).__name__}")
    _known(raw, SPEC_KEYS, "", bad)
    method, n_trials, seed = raw.get("method", "grid"), raw.get("n_trials"), raw.get("seed", 0)
    if method not in METHODS:
        raise bad(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if (n_trials is not None or method != "grid") and not _is_int(n_trials, 1):
        raise bad(f"n_trials must be an integer >= 1 (method: {method} needs it), got {n_trials!r}")
    if not _is_int(seed):
        raise bad(f"seed must be an integer, got {seed!r}")
    m = raw.get("metric") or {}
    m = {"name": m} if isinstance(m, str) else m
    if not isinstance(m, dict):
        raise bad(f"metric must be a mapping {{name, goal}}, got {m!r}")
    _known(m, ("name", "goal"), "metric: ", bad)
    metric, goal = m.get("name", "acc_video"), m.get("goal")
    if not isinstance(metric, str) or not metric:
        raise bad(f"metric.name must be a metric name such as acc_video, got {metric!r}")
    if goal not in (None, "maximize", "minimize"):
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
    return SweepSpec(method, params, n_trials, seed, metric, goal or default_goal(metric), name,
                     raw.get("description"), _parse_pruner(raw.get("pruner"), bad), raw, source)


def _parse_pruner(v: Any, bad) -> dict | None:
    v = {"name": v} if isinstance(v, str) else v
    if v is None or (isinstance(v, dict) and v.get("name") == "none"):
        return None
    if not isinstance(v, dict):
        raise bad(f"pruner must be median, none or a mapping {{name, monitor, ...}}, got {v!r}")
    _known(v, PRUNER_KEYS, "pruner: ", bad)
    if v.get("name", "median") != "median":
        raise bad(f"pruner.name must be median or none, got {v.get('name')!r}")
    out = {"name": "median", "monitor": v.get("monitor", "train/loss"),
           "n_startup_trials": v.get("n_startup_trials", 5), "n_warmup_steps": v.get("n_warmup_steps", 0)}
    if not isinstance(out["monitor"], str) or not out["monitor"]:
        raise bad(f"pruner.monitor must be a metric logged every epoch such as train/loss, got {out['monitor']!r}")
    for k in ("n_startup_trials", "n_warmup_steps"):
        if not _is_int(out[k], 0):
            raise bad(f"pruner.{k} must be an integer >= 0, got {out[k]!r}")
    return out


def _parse_param(key: str, v: Any, method: str, bad) -> Param:
    parts, where = key.split("."), f"parameters.{key}: "
    if not all(parts):
        raise bad(f"parameters: {key!r} is not a dotted config key such as model.init_args.encoder.hidden")
    if parts[0] not in SECTIONS:
        raise bad(f"{where}{parts[0]!r} is not a config section (sections: {', '.join(SECTIONS)})")
    if key == "trainer.default_root_dir":
        raise bad(f"{where}the sweep sets each trial's run directory itself")
    if isinstance(v, list) and not v:
        raise bad(f"{where}empty list of values")
    if not isinstance(v, dict):
        return Param(key, "values", list(v)) if isinstance(v, list) else Param(key, "constant", [v])
    _known(v, PARAM_KEYS, where, bad, "; a mapping value must be wrapped: {value: {...}}")
    dist = v.get("distribution")
    if dist is not None and dist not in DISTRIBUTIONS:
        raise bad(f"{where}unknown distribution {dist!r} (supported: {', '.join(DISTRIBUTIONS)})")
    if "value" in v:
        if set(v) - {"value", "distribution"} or dist not in (None, "constant"):
            raise bad(f"{where}'value' (a constant) goes alone")
        return Param(key, "constant", [v["value"]])
    if "values" in v:
        if set(v) - {"values", "distribution"} or dist not in (None, "categorical"):
            raise bad(f"{where}'values' goes alone (or with distribution: categorical)")
        if not isinstance(v["values"], list) or not v["values"]:
            raise bad(f"{where}values must be a non-empty list, got {v['values']!r}")
        return Param(key, "values", list(v["values"]))
    if dist in (None, "categorical", "constant"):
        raise bad(f"{where}give a list of values, {{values: [...]}}, {{value: x}} or "
                  f"{{distribution: uniform|log_uniform|int_uniform, min, max}}")
    if method == "grid":
        raise bad(f"{where}grid search needs a list of values, not a {dist} distribution (use method: random or tpe)")
    if set(v) != {"distribution", "min", "max"}:
        raise bad(f"{where}distribution {dist} needs exactly min and max")
    lo, hi, integer = v["min"], v["max"], dist == "int_uniform"
    if not all(_is_int(x) or (not integer and isinstance(x, float)) for x in (lo, hi)):
        raise bad(f"{where}min and max must be {'integers' if integer else 'numbers'}, got {lo!r}, {hi!r}")
    if not lo <= hi:
        raise bad(f"{where}min ({lo}) must be <= max ({hi})")
    if dist == "log_uniform" and lo <= 0:
        raise bad(f"{where}log_uniform needs min > 0 (min and max are the values, not their logs)")
    return Param(key, dist, low=lo, high=hi)


def load_spec(path: str | Path) -> SweepSpec:
    return parse_spec(read_yaml(path), str(path))
