"""One trial: its id, its record (what trials.json holds and the study keeps), its config (the swept values set
into the base config's sections, checked with fit's parser), its command line and the metrics of its run."""
from __future__ import annotations

import hashlib
import json
import math
import sys
import tempfile
from copy import deepcopy
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

import yaml

from manipred.core.errors import ConfigError, user_error
from manipred.core.io import read_yaml, safe_filename, write_text
from manipred.core.typed_config import lookup
from manipred.training.sweep.spec import MAIN_METRICS, SECTIONS, SweepSpec


@dataclass
class Trial:
    id: str = ""
    number: int | None = None
    status: str = "pending"  # done | pruned | failed | interrupted | running
    params: dict = field(default_factory=dict)
    metric: float | None = None
    metrics: dict = field(default_factory=dict)
    error: str | None = None
    dir: Path = Path()
    command: list[str] = field(default_factory=list)
    started: str | None = None
    finished: str | None = None
    seconds: float | None = None
    returncode: int | None = None

    def record(self) -> dict:
        return {**asdict(self), "dir": str(self.dir)}

    @classmethod
    def from_record(cls, r: dict) -> "Trial":
        return cls(**{**r, "dir": Path(r["dir"])})

    def read_metrics(self, metric: str) -> bool:
        """The run's metrics.json: the main metrics, ``metric`` (a dotted key) and, for a crossval, its std."""
        try:
            m = json.loads((self.dir / "metrics.json").read_text())
        except (OSError, json.JSONDecodeError):
            return False
        m = m if isinstance(m, dict) else {}
        self.metrics = {k: m[k] for k in (*MAIN_METRICS, metric) if _number(m.get(k)) is not None}
        self.metric = _number(lookup(m, metric))
        if self.metric is not None:
            self.metrics[metric] = self.metric
        if (std := _number(lookup(m.get("std"), metric))) is not None:
            self.metrics[f"{metric}_std"] = std
        return True


def now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def trial_command(base: Path, params_file: Path, trial_dir: Path, crossval: bool,
                  overrides: Sequence[str] = ()) -> list[str]:
    """``fit`` (or ``crossval``) over the base config and the trial's values; fit's options override both."""
    cmd = [sys.executable, "-m", "manipred.apps.cli", "crossval" if crossval else "fit", "--config", str(base),
           "--config", str(params_file)]
    return [*cmd, *(["--out", str(trial_dir)] if crossval else [f"--trainer.default_root_dir={trial_dir}"]),
            *overrides]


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


def check_trials(base: Path, base_cfg: dict, spec: SweepSpec, overrides: list[str]) -> int:
    """The first trial's config and one per other value of each parameter, parsed by fit's own parser (nothing
    built): a ``ConfigError`` naming the parameter and value at the first problem; returns how many passed."""
    from manipred.training.lightning_cli import parse_config

    values = {p.key: p.values or list(dict.fromkeys([p.low, p.high])) for p in spec.params}  # a range: both ends
    first = {k: v[0] for k, v in values.items()}
    sets = [(None, first), *((k, {**first, k: x}) for k, v in values.items() for x in v[1:])]
    with tempfile.TemporaryDirectory(prefix="manipred-sweep-check-") as tmp:
        def problem(params: dict) -> str | None:
            write_params(Path(tmp) / "sweep_params.yaml", base_cfg, params)
            try:
                parse_config(["fit", "--config", str(base), "--config", str(Path(tmp) / "sweep_params.yaml"),
                              f"--trainer.default_root_dir={tmp}", *overrides])
            except Exception as e:  # noqa: BLE001 - only what the CLI would print as one line is the user's
                if (line := user_error(e)) is None:
                    raise
                return str(line)
            return None

        for key, params in sets:
            if (msg := problem(params)) is None:
                continue
            if key is None:  # the first set: is it the base config itself, or which parameter alone breaks it?
                if (base_msg := problem({})) is not None:
                    raise ConfigError(base_msg if str(base) in base_msg else f"{base}: {base_msg}")
                key = next((k for k in params if problem({k: params[k]}) is not None), None)
            if key is None:
                raise ConfigError(f"{spec.source}: the trial {params} does not parse as a fit config: {msg}")
            raise ConfigError(f"{spec.source}: parameters.{key} = {params[key]!r}: {msg}")
    return len(sets)


def split_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the sweep's own arguments, fit's config options): every option under a fit config section
    (``--trainer.max_epochs 5``, ``--data.fold=s02``) is taken out as one ``--key=value`` token, in order."""
    own, fit, args = [], [], iter(argv)
    for a in args:
        if not a.startswith("--") or a[2:].split("=", 1)[0].split(".")[0] not in SECTIONS:
            own.append(a)
        elif "=" in a:
            fit.append(a)
        elif (value := next(args, "--")).startswith("--"):
            raise ConfigError(f"{a}: needs a value ({a} VALUE or {a}=VALUE; passed to every trial)")
        else:
            fit.append(f"{a}={value}")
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
