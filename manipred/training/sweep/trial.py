"""One trial: its id, its record (what trials.json holds and the study keeps), its config (the swept values
set into the base config's sections), its command line and the metrics read back from its run."""
from __future__ import annotations

import hashlib
import json
import math
import sys
from copy import deepcopy
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import read_yaml, safe_filename, write_text
from manipred.training.sweep.spec import MAIN_METRICS, SECTIONS

FIELDS = ("id", "number", "status", "params", "metric", "metrics", "error", "dir", "command", "started",
          "finished", "seconds", "returncode")


@dataclass
class Trial:
    id: str
    params: dict
    dir: Path
    number: int | None = None
    status: str = "pending"  # done | pruned | failed | interrupted | running
    metric: float | None = None
    metrics: dict = field(default_factory=dict)
    error: str | None = None
    command: list[str] = field(default_factory=list)
    started: str | None = None
    finished: str | None = None
    seconds: float | None = None
    returncode: int | None = None

    def record(self) -> dict:
        return {k: str(self.dir) if k == "dir" else getattr(self, k) for k in FIELDS}

    @classmethod
    def from_record(cls, r: dict) -> "Trial":
        return cls(**{k: Path(r[k]) if k == "dir" else r[k] for k in FIELDS if k in r})

    def read_metrics(self, metric: str) -> bool:
        """The run's metrics.json: the main metrics, ``metric`` (a dotted key) and, for a crossval, its std."""
        try:
            m = json.loads((self.dir / "metrics.json").read_text())
        except (OSError, json.JSONDecodeError):
            return False
        m = m if isinstance(m, dict) else {}
        self.metrics = {k: m[k] for k in (*MAIN_METRICS, metric) if _number(m.get(k)) is not None}
        self.metric = _number(_dotted(m, metric))
        if self.metric is not None:
            self.metrics[metric] = self.metric
        std = _number(_dotted(m.get("std"), metric))
        if std is not None:
            self.metrics[f"{metric}_std"] = std
        return True


def now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def _dotted(d: Any, dotted: str) -> Any:
    for p in dotted.split("."):
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def trial_command(base: Path, params_file: Path, trial_dir: Path, crossval: bool,
                  overrides: Sequence[str] = ()) -> list[str]:
    """``fit`` (or ``crossval``) over the base config and the trial's values, then fit's options given to the
    sweep, which override both."""
    cmd = [sys.executable, "-m", "manipred.apps.cli"]
    if crossval:
        return [*cmd, "crossval", "--config", str(base), "--config", str(params_file), "--out", str(trial_dir),
                *overrides]
    return [*cmd, "fit", "--config", str(base), "--config", str(params_file),
            f"--trainer.default_root_dir={trial_dir}", *overrides]


def short_names(keys: list[str]) -> dict[str, str]:
    """The shortest unique dotted suffix of each key, ``init_args`` left out (``...optimizer.init_args.lr`` -> lr)."""
    parts = {k: [p for p in k.split(".") if p != "init_args"] or k.split(".") for k in keys}
    n = dict.fromkeys(keys, 1)
    while True:
        names = {k: ".".join(parts[k][-n[k]:]) for k in keys}
        clash = [k for k in keys if list(names.values()).count(names[k]) > 1 and n[k] < len(parts[k])]
        if not clash:
            return names
        for k in clash:
            n[k] += 1


def fmt_value(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ",".join(fmt_value(x) for x in v)
    if isinstance(v, dict):
        return ",".join(f"{k}:{fmt_value(x)}" for k, x in v.items())
    return str(v)


def trial_id(params: dict, shown: dict[str, str], number: int | None = None) -> str:
    """``[<number>-]name=value-...-<hash>``: the study's trial number (unique across workers), the values of
    the keys in ``shown`` (key -> short name), and a hash of every value."""
    digest = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:6]
    readable = safe_filename("-".join(f"{shown[k]}={fmt_value(v)}" for k, v in params.items() if k in shown),
                             keep="-_.=,+")[:80]
    tid = f"{readable}-{digest}" if readable else f"t-{digest}"
    return tid if number is None else f"{number:03d}-{tid}"


def load_config(path: Path) -> dict:
    data = read_yaml(path)
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping, got {type(data).__name__}")
    return data or {}


def overlay(base: dict, params: dict) -> dict:
    """The top-level sections of ``base`` that ``params`` touch, whole, with the dotted values set in them.

    Whole sections, because a second ``--config`` replaces a free-form mapping such as ``encoder: {...}``
    rather than merging it. A registry shorthand on the way (``encoder: lstm``) becomes ``{name: lstm}``."""
    out: dict = {}
    for key, value in params.items():
        top, *inner = key.split(".")
        if not inner:
            out[top] = deepcopy(value)
            continue
        node = out.setdefault(top, deepcopy(base.get(top)))
        if node is None:
            node = out[top] = {}
        if not isinstance(node, dict):
            raise ConfigError(f"parameters.{key}: the base config's {top} is {node!r}, not a mapping")
        for i, p in enumerate(inner[:-1]):
            nxt = node.get(p)
            if nxt is None or isinstance(nxt, str):
                nxt = node[p] = {} if nxt is None else {"name": nxt}
            elif not isinstance(nxt, dict):
                raise ConfigError(f"parameters.{key}: the base config's {'.'.join([top, *inner[:i + 1]])} is "
                                  f"{nxt!r}, not a mapping (sweep that key itself)")
            node = nxt
        node[inner[-1]] = deepcopy(value)
    return out


def write_params(path: Path, base_cfg: dict, params: dict, pruning: dict | None = None) -> None:
    """The trial's second config file; ``pruning`` (a callback's class_path/init_args) is appended to the
    base config's ``trainer.callbacks``."""
    cfg = overlay(base_cfg, params)
    if pruning is not None:
        trainer = cfg["trainer"] if isinstance(cfg.get("trainer"), dict) else deepcopy(base_cfg.get("trainer") or {})
        callbacks = trainer.get("callbacks") or []
        trainer["callbacks"] = [*(callbacks if isinstance(callbacks, list) else [callbacks]), pruning]
        cfg["trainer"] = trainer
    write_text(path, "# written by manipred sweep: the swept values merged into the base config's sections\n"
               + yaml.safe_dump(cfg, sort_keys=False))


def split_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the sweep's own arguments, fit's config options): every option under a fit config section
    (``--trainer.max_epochs 5``, ``--data.fold=s02``) is taken out as one ``--key=value`` token, in order."""
    own: list[str] = []
    fit: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        key = a[2:].split("=", 1)[0] if a.startswith("--") else ""
        if key.split(".")[0] not in SECTIONS:
            own.append(a)
        elif "=" in a:
            fit.append(a)
        elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            fit.append(f"{a}={argv[i + 1]}")
            i += 1
        else:
            raise ConfigError(f"{a}: needs a value ({a} VALUE or {a}=VALUE; passed to every trial)")
        i += 1
    return own, fit


def check_overrides(overrides: list[str], swept: list[str]) -> None:
    """A fit option may not set what the sweep sets: a swept key, a section around it or a key inside it, or
    the trial's run directory."""
    for o in overrides:
        key = o[2:].split("=", 1)[0]
        if key == "trainer.default_root_dir":
            raise ConfigError(f"{o}: the sweep sets each trial's run directory itself")
        clash = [k for k in swept if k == key or k.startswith(key + ".") or key.startswith(k + ".")]
        if clash:
            raise ConfigError(f"{o}: {clash[0]} is swept by the sweep spec; set it there "
                              f"(a constant: '{clash[0]}: VALUE') or drop the option")
