"""Weights & Biases sweeps: a SWEEP spec as a ``wandb sweep`` config, and one agent-chosen trial run in-process."""
from __future__ import annotations

import json
import os
import shlex
from pathlib import Path
from typing import Any, Sequence

from manipred.core.errors import ConfigError
from manipred.training.sweep.overlay import check_overrides, load_config, write_params
from manipred.training.sweep.spec import Param, SweepSpec, parse_spec
from manipred.training.sweep.trial import short_names, trial_command, trial_id


def _wandb_param(p: Param) -> dict:
    if p.kind == "constant":
        return {"value": p.values[0]}
    if p.kind == "values":
        return {"values": p.values}
    dist = "log_uniform_values" if p.kind == "log_uniform" else p.kind
    return {"distribution": dist, "min": p.low, "max": p.high}


def to_wandb_spec(spec: SweepSpec | dict, base_config: str = "BASE.yaml", crossval: bool = False,
                  direct: bool = False, overrides: Sequence[str] = ()) -> dict:
    """Our SWEEP spec as a ``wandb sweep`` config (see :mod:`manipred.training.sweep`); ``overrides`` (fit's
    ``--key=value`` options) go into its command."""
    if isinstance(spec, dict):
        spec = parse_spec(spec)
    out: dict[str, Any] = {}
    if spec.name:
        out["name"] = spec.name
    if spec.description:
        out["description"] = spec.description
    out["program"] = "manipred/apps/cli.py"
    out["method"] = {"tpe": "bayes"}.get(spec.method, spec.method)  # W&B's model-based search
    out["metric"] = {"name": spec.metric, "goal": spec.goal}
    out["parameters"] = {p.key: _wandb_param(p) for p in spec.params}
    head = ["${env}", "${interpreter}", "-m", "manipred.apps.cli"]
    if direct:
        sub = ["crossval", "--config", str(base_config)] if crossval else ["fit", "--config", str(base_config)]
        out["command"] = [*head, *sub, *overrides, "${args}"]
    else:
        out["command"] = [*head, "sweep", "--config", str(base_config), *(["--crossval"] if crossval else []),
                          "--trial", "${args_json_file}", *overrides]
    return out


def run_trial(base: str | Path, params_file: str | Path, out: str | Path | None = None, crossval: bool = False,
              overrides: Sequence[str] = ()) -> int:
    """One trial from a JSON file of dotted key -> value (what ``wandb agent`` writes for ``${args_json_file}``),
    merged like a local trial (``overrides``: fit's ``--key=value`` options) and run in this process."""
    base, params_file = Path(base), Path(params_file)
    try:
        params = json.loads(params_file.read_text())
    except OSError as e:
        raise ConfigError(f"{params_file}: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{params_file}: not valid JSON ({e})") from None
    if not isinstance(params, dict):
        raise ConfigError(f"{params_file}: must be a JSON object of dotted config keys to values")
    check_overrides(list(overrides), list(params))
    base_cfg = load_config(base)
    if out is None:
        tid = trial_id(params, short_names(list(params)))
        run_id = os.environ.get("WANDB_RUN_ID")
        out = Path("runs") / "sweeps" / f"wandb-{os.environ.get('WANDB_SWEEP_ID', 'local')}" / (
            f"{tid}-{run_id}" if run_id else tid)
    out = Path(out)
    write_params(out / "sweep_params.yaml", base_cfg, params)
    cmd = trial_command(base, out / "sweep_params.yaml", out, crossval, overrides)[3:]
    print(f"trial {out}: manipred {shlex.join(cmd)}", flush=True)
    return run_command(cmd)


def run_command(cmd: list[str]) -> int:
    """``manipred fit ...`` or ``manipred crossval ...`` in this process (a W&B agent's trial logs into the
    agent's run): the sweep calls the commands below it directly, never the CLI entry point above it."""
    from manipred.core import plugins

    plugins.load(plugins.paths_in_argv(cmd[1:]))
    args = plugins.without_plugin_options(cmd[1:])
    if cmd[0] == "crossval":
        from manipred.training.crossval import main

        return main(args)
    from manipred.training.pipeline import fit

    return fit(args)
