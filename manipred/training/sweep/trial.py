"""One trial: its id, its record (what trials.json holds and the study keeps), its command line and the metrics
read back from its run."""
from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

from manipred.core.io import safe_filename
from manipred.training.sweep.spec import MAIN_METRICS

FIELDS = ("id", "number", "status", "params", "metric", "metrics", "error", "dir", "command", "started",
          "finished", "seconds", "returncode")


@dataclass
class Trial:
    id: str
    params: dict
    dir: Path
    number: int | None = None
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
        return {k: str(self.dir) if k == "dir" else getattr(self, k) for k in FIELDS}

    @classmethod
    def from_record(cls, r: dict) -> "Trial":
        return cls(**{k: Path(r[k]) if k == "dir" else r[k] for k in FIELDS if k in r})


def now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def get_dotted(d: dict, dotted: str) -> Any:
    for p in dotted.split("."):
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def as_number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def read_metrics(trial: Trial, metric: str) -> bool:
    path = trial.dir / "metrics.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if not isinstance(m, dict):
        m = {}
    trial.metrics = {k: m[k] for k in (*MAIN_METRICS, metric) if as_number(m.get(k)) is not None}
    trial.metric = as_number(get_dotted(m, metric))
    if trial.metric is not None:
        trial.metrics[metric] = trial.metric
    std = as_number(get_dotted(m["std"], metric)) if isinstance(m.get("std"), dict) else None
    if std is not None:  # a crossval run: the spread over folds
        trial.metrics[f"{metric}_std"] = std
    return True


def trial_command(base: Path, params_file: Path, trial_dir: Path, crossval: bool,
                  overrides: Sequence[str] = ()) -> list[str]:
    """The trial's ``fit`` (or ``crossval``) command: the base config, the trial's values, its run directory,
    then fit's options given to the sweep (``--trainer.max_epochs=5``, ...), which override both configs."""
    cmd = [sys.executable, "-m", "manipred.apps.cli"]
    if crossval:
        return [*cmd, "crossval", "--config", str(base), "--config", str(params_file), "--out", str(trial_dir),
                *overrides]
    return [*cmd, "fit", "--config", str(base), "--config", str(params_file),
            f"--trainer.default_root_dir={trial_dir}", *overrides]


def param_hash(params: dict) -> str:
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
    """``[<number>-]name=value-...-<hash>``: the study's trial number (unique across workers), then readable
    from the keys in ``shown`` (key -> short name), and a hash of every value."""
    readable = safe_filename("-".join(f"{shown[k]}={fmt_value(v)}" for k, v in params.items() if k in shown),
                             keep="-_.=,+")[:80]
    tid = f"{readable}-{param_hash(params)}" if readable else f"t-{param_hash(params)}"
    return tid if number is None else f"{number:03d}-{tid}"
