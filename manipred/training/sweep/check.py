"""A sweep checked before it runs: the first trial's config and one per other value of each parameter, parsed
by fit's own parser (nothing built, no data read), so a misspelled key or a bad value is one line naming the
parameter before any training."""
from __future__ import annotations

import tempfile
from pathlib import Path

from manipred.core.errors import ConfigError, user_error
from manipred.training.sweep.spec import Param, SweepSpec
from manipred.training.sweep.trial import write_params


def _values(p: Param) -> list:
    if p.kind in ("constant", "values"):
        return list(p.values)
    return [p.low, p.high] if p.low != p.high else [p.low]


def check_trials(base: Path, base_cfg: dict, spec: SweepSpec, overrides: list[str]) -> int:
    """Raises a ``ConfigError`` naming the parameter and value at the first problem; returns how many configs
    were checked."""
    from manipred.training.lightning_cli import parse_config

    first = {p.key: _values(p)[0] for p in spec.params}
    sets = [(None, first), *((p.key, {**first, p.key: v}) for p in spec.params for v in _values(p)[1:])]
    with tempfile.TemporaryDirectory(prefix="manipred-sweep-check-") as tmp:
        def problem(params: dict) -> str | None:
            write_params(Path(tmp) / "sweep_params.yaml", base_cfg, params)
            try:
                parse_config(["fit", "--config", str(base), "--config", str(Path(tmp) / "sweep_params.yaml"),
                              f"--trainer.default_root_dir={tmp}", *overrides])
            except Exception as e:  # noqa: BLE001 - only what the CLI would print as one line is the user's
                line = user_error(e)
                if line is None:
                    raise
                return str(line)
            return None

        for key, params in sets:
            msg = problem(params)
            if msg is None:
                continue
            if key is None:  # the first set: is it the base config itself, or which parameter alone breaks it?
                base_msg = problem({})
                if base_msg is not None:
                    raise ConfigError(base_msg if str(base) in base_msg else f"{base}: {base_msg}")
                key = next((k for k in params if problem({k: params[k]}) is not None), None)
            if key is None:
                raise ConfigError(f"{spec.source}: the trial {params} does not parse as a fit config: {msg}")
            raise ConfigError(f"{spec.source}: parameters.{key} = {params[key]!r}: {msg}")
    return len(sets)
