"""Checking a sweep before it runs: the config of the first trial and of each other value of each parameter,
parsed by fit's own parser (nothing built, no data read), so a misspelled key or a bad value is one line naming
the parameter before any training."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from manipred.core.errors import ConfigError, user_error
from manipred.training.sweep.overlay import write_params
from manipred.training.sweep.spec import Param, SweepSpec


def _values(p: Param) -> list[Any]:
    if p.kind in ("constant", "values"):
        return list(p.values)
    return [p.low, p.high] if p.low != p.high else [p.low]


def parameter_sets(spec: SweepSpec) -> list[tuple[str | None, dict]]:
    """(the parameter that differs from the first set, or None for the first, the values): every value of every
    parameter appears in one set, with the others at their first value."""
    first = {p.key: _values(p)[0] for p in spec.params}
    sets: list[tuple[str | None, dict]] = [(None, first)]
    for p in spec.params:
        for v in _values(p)[1:]:
            sets.append((p.key, {**first, p.key: v}))
    return sets


def check_trials(base: Path, base_cfg: dict, spec: SweepSpec, overrides: list[str]) -> int:
    """Parse each of :func:`parameter_sets` as ``fit --config BASE --config <values> <overrides>``; the first
    problem is a ``ConfigError`` naming the parameter and value. Returns how many configs were checked."""
    from manipred.training.lightning_cli import parse_config

    def problem(params: dict, tmp: Path) -> str | None:
        f = tmp / "sweep_params.yaml"
        write_params(f, base_cfg, params)
        try:
            parse_config(["fit", "--config", str(base), "--config", str(f), f"--trainer.default_root_dir={tmp}",
                          *overrides])
        except Exception as e:  # noqa: BLE001 - only what the CLI would print as one line is the user's
            line = user_error(e)
            if line is None:
                raise
            return line
        return None

    sets = parameter_sets(spec)
    with tempfile.TemporaryDirectory(prefix="manipred-sweep-check-") as tmp:
        for key, params in sets:
            msg = problem(params, Path(tmp))
            if msg is None:
                continue
            if key is None:  # the first set: the base config itself, or which parameter alone breaks it?
                base_msg = problem({}, Path(tmp))
                if base_msg is not None:
                    raise ConfigError(base_msg if str(base) in base_msg else f"{base}: {base_msg}")
                key = next((k for k in params if problem({k: params[k]}, Path(tmp)) is not None), None)
            if key is None:
                raise ConfigError(f"{spec.source}: the trial {params} does not parse as a fit config: {msg}")
            raise ConfigError(f"{spec.source}: parameters.{key} = {params[key]!r}: {msg}")
    return len(sets)
