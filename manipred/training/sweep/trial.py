"""One trial: its record (what trials.json holds), its command line and the metrics read back from its run."""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

from manipred.training.sweep.spec import MAIN_METRICS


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
