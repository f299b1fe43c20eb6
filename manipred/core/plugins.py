"""Third-party components: Python entry points in group ``manipred.core.plugins`` and plugin files/folders
named by the user (``--plugins PATH`` or ``plugins: [PATH]`` in a config). Nothing else is ever imported."""
from __future__ import annotations

import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path

from manipred.core.errors import ConfigError

GROUP = "manipred.core.plugins"
_loaded: set[str] = set()


def load_entry_points() -> list[str]:
    """Import every module/callable advertised in the ``manipred.core.plugins`` entry-point group."""
    done = []
    for ep in entry_points(group=GROUP):
        if ep.value in _loaded:
            continue
        try:
            obj = ep.load()
        except Exception as e:  # a broken third-party package must not look like a manipred bug
            raise ConfigError(f"plugin entry point {ep.name!r} ({ep.value}) failed to load: {e}") from None
        if callable(obj) and not isinstance(obj, type):
            obj()
        _loaded.add(ep.value)
        done.append(ep.name)
    return done


def load_path(path: str | Path) -> list[str]:
    """Import a plugin ``.py`` file, or every ``*.py`` file (not starting with ``_``) of a folder."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.glob("*.py") if not p.name.startswith("_"))
    elif path.is_file() and path.suffix == ".py":
        files = [path]
    else:
        raise ConfigError(f"plugin path {path}: not a .py file or a folder")
    done = []
    for f in files:
        key = str(f.resolve())
        if key in _loaded:
            continue
        name = f"manipred_plugin_{f.stem}_{abs(hash(key)) % 10**8}"
        try:
            spec = importlib.util.spec_from_file_location(name, f)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            spec.loader.exec_module(module)
        except (OSError, SyntaxError, ImportError) as e:
            sys.modules.pop(name, None)
            raise ConfigError(f"plugin file {f}: cannot load ({type(e).__name__}: {e})") from None
        _loaded.add(key)
        done.append(str(f))
    return done


def load(paths: list[str] | None = None) -> list[str]:
    out = load_entry_points()
    for p in paths or []:
        out += load_path(p)
    return out


def paths_in_argv(argv: list[str]) -> list[str]:
    """``--plugins X`` / ``--plugins=X`` on the command line, plus ``plugins:`` in any ``--config`` YAML."""
    paths, it = [], iter(argv)
    for a in it:
        if a in ("--plugins", "--config"):
            value = next(it, None)
            if value is not None:
                paths += [value] if a == "--plugins" else _config_plugins(value)
        elif a.startswith("--plugins="):
            paths.append(a.split("=", 1)[1])
    return paths


def _config_plugins(cfg: str) -> list[str]:
    import yaml

    try:
        data = yaml.safe_load(Path(cfg).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return []  # the real parser reports the problem with the file
    found = data.get("plugins") if isinstance(data, dict) else None
    found = [found] if isinstance(found, str) else list(found or [])
    return [str((Path(cfg).parent / p)) if not Path(p).is_absolute() and not Path(p).exists() else p for p in found]


def without_plugin_options(argv: list[str]) -> list[str]:
    out, value_next = [], False
    for a in argv:
        if not value_next and a != "--plugins" and not a.startswith("--plugins="):
            out.append(a)
        value_next = a == "--plugins" and not value_next
    return out
