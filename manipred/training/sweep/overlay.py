"""A trial's config: the swept dotted values set into the base config's sections, written as a second config
file (so values keep their YAML types)."""
from __future__ import annotations

from copy import deepcopy
from pathlib import Path

import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import read_yaml, write_text
from manipred.training.sweep.spec import SECTIONS


def load_config(path: Path) -> dict:
    data = read_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping, got {type(data).__name__}")
    return data


def overlay(base: dict, params: dict) -> dict:
    """The top-level sections of ``base`` that ``params`` touch, whole, with the dotted values set in them.

    Loaded as a second ``--config`` after the base, they give exactly the base with those values replaced
    (whole sections, because a free-form mapping such as ``encoder: {...}`` is replaced, not merged). A
    registry shorthand met on the way (``encoder: lstm``) is expanded to ``{name: lstm}``.
    """
    out: dict = {}
    for key, value in params.items():
        parts = key.split(".")
        top = parts[0]
        if top not in out:
            out[top] = deepcopy(base.get(top)) if top in base else ({} if len(parts) > 1 else None)
        if len(parts) == 1:
            out[top] = deepcopy(value)
            continue
        node = out[top]
        if node is None:
            node = out[top] = {}
        if not isinstance(node, dict):
            raise ConfigError(f"parameters.{key}: the base config's {top} is {node!r}, not a mapping")
        for i, p in enumerate(parts[1:-1], 1):
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            elif isinstance(nxt, str):
                nxt = node[p] = {"name": nxt}
            elif not isinstance(nxt, dict):
                raise ConfigError(f"parameters.{key}: the base config's {'.'.join(parts[:i + 1])} is {nxt!r}, "
                                  f"not a mapping (sweep that key itself)")
            node = nxt
        node[parts[-1]] = deepcopy(value)
    return out


def write_params(path: Path, base_cfg: dict, params: dict, pruning: dict | None = None) -> None:
    """The trial's second config file; ``pruning`` (a callback's class_path/init_args) is appended to the
    base config's ``trainer.callbacks``."""
    cfg = overlay(base_cfg, params)
    if pruning is not None:
        trainer = cfg.get("trainer") if isinstance(cfg.get("trainer"), dict) else deepcopy(base_cfg.get("trainer") or {})
        callbacks = trainer.get("callbacks") or []
        trainer["callbacks"] = [*(callbacks if isinstance(callbacks, list) else [callbacks]), pruning]
        cfg["trainer"] = trainer
    write_text(path, "# written by manipred sweep: the swept values merged into the base config's sections\n"
               + yaml.safe_dump(cfg, sort_keys=False))


def split_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the sweep's own arguments, fit's config options): every option under a fit config section
    (``--trainer.max_epochs 5``, ``--model.init_args.encoder.hidden=32``, ``--data.fold s02``,
    ``--seed_everything 3``) is taken out, as one ``--key=value`` token each, in the order given."""
    own: list[str] = []
    fit: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        key = a[2:].split("=", 1)[0] if a.startswith("--") else ""
        if key.split(".")[0] not in SECTIONS:
            own.append(a)
            i += 1
        elif "=" in a:
            fit.append(a)
            i += 1
        elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            fit.append(f"{a}={argv[i + 1]}")
            i += 2
        else:
            raise ConfigError(f"{a}: needs a value ({a} VALUE or {a}=VALUE; passed to every trial)")
    return own, fit


def check_overrides(overrides: list[str], swept: list[str]) -> None:
    """A fit option may not set what the sweep sets: a swept key (or a section around it / a key inside it)
    or the trial's run directory."""
    for o in overrides:
        key = o[2:].split("=", 1)[0]
        if key == "trainer.default_root_dir":
            raise ConfigError(f"{o}: the sweep sets each trial's run directory itself")
        clash = [k for k in swept if k == key or k.startswith(key + ".") or key.startswith(k + ".")]
        if clash:
            raise ConfigError(f"{o}: {clash[0]} is swept by the sweep spec; set it there "
                              f"(a constant: '{clash[0]}: VALUE') or drop the option")
