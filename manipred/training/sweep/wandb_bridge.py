"""Weights & Biases sweeps: a SWEEP spec as a ``wandb sweep`` config, and one agent-chosen trial run in-process."""
from __future__ import annotations

import json
import os
import shlex
from pathlib import Path
from typing import Sequence

from manipred.core.errors import ConfigError
from manipred.training.sweep.spec import Param, SweepSpec, parse_spec
from manipred.training.sweep.trial import (check_overrides, load_config, short_names, trial_command, trial_id,
                                           write_params)


def _wandb_param(p: Param) -> dict:
    if p.kind in ("constant", "values"):
        return {"value": p.values[0]} if p.kind == "constant" else {"values": p.values}
    return {"distribution": "log_uniform_values" if p.kind == "log_uniform" else p.kind, "min": p.low, "max": p.high}


def to_wandb_spec(spec: SweepSpec | dict, base_config: str = "BASE.yaml", crossval: bool = False,
                  direct: bool = False, overrides: Sequence[str] = ()) -> dict:
    """``direct``: the command is ``fit ... ${args}`` instead of ``sweep --trial ${args_json_file}`` (which
    keeps the values' YAML types)."""
    spec = parse_spec(spec) if isinstance(spec, dict) else spec
    check_overrides(list(overrides), [p.key for p in spec.params])
    out = {k: v for k, v in (("name", spec.name), ("description", spec.description)) if v}
    out.update(program="manipred/apps/cli.py", method={"tpe": "bayes"}.get(spec.method, spec.method),
               metric={"name": spec.metric, "goal": spec.goal},
               parameters={p.key: _wandb_param(p) for p in spec.params})
    head = ["${env}", "${interpreter}", "-m", "manipred.apps.cli"]
    if direct:
        out["command"] = [*head, "crossval" if crossval else "fit", "--config", str(base_config), *overrides,
                          "${args}"]
    else:
        out["command"] = [*head, "sweep", "--config", str(base_config), *(["--crossval"] if crossval else []),
                          "--trial", "${args_json_file}", *overrides]
    return out


def run_trial(base: str | Path, params_file: str | Path, out: str | Path | None = None, crossval: bool = False,
              overrides: Sequence[str] = ()) -> int:
    """One trial from the JSON file of dotted key -> value that ``wandb agent`` writes, merged like a local
    trial and run in this process (a W&B agent's trial logs into the agent's run)."""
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
        tid, run_id = trial_id(params, short_names(list(params))), os.environ.get("WANDB_RUN_ID")
        out = Path("runs") / "sweeps" / f"wandb-{os.environ.get('WANDB_SWEEP_ID', 'local')}" / (
            f"{tid}-{run_id}" if run_id else tid)
    out = Path(out)
    write_params(out / "sweep_params.yaml", base_cfg, params)
    cmd = trial_command(base, out / "sweep_params.yaml", out, crossval, overrides)[3:]
    print(f"trial {out}: manipred {shlex.join(cmd)}", flush=True)
    from manipred.core import plugins

    plugins.load(plugins.paths_in_argv(cmd[1:]))
    args = plugins.without_plugin_options(cmd[1:])
    if cmd[0] == "crossval":  # the commands below the sweep, never the CLI entry point above it
        from manipred.training.crossval import main

        return main(args)
    from manipred.training.pipeline import fit

    return fit(args)
