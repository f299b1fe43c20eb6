"""Name -> factory switchboard for every pluggable part (backbone, tracker, encoder, head, baseline, dataset, decision).

``register(kind, name)`` decorates a class or factory; ``build(kind, spec)`` makes one from a name, a
``{name: ..., **kwargs}`` dict, or a ``{class_path: ..., init_args: {...}}`` dict (anything importable).
"""
from __future__ import annotations

import difflib
import fnmatch
import importlib
import inspect
from dataclasses import dataclass
from typing import Any, Callable

from manipred.errors import ConfigError

KINDS = ("backbone", "tracker", "encoder", "head", "baseline", "dataset", "decision")


@dataclass(frozen=True)
class Entry:
    kind: str
    name: str
    factory: Callable[..., Any]
    description: str
    origin: str  # module that registered it


_REGISTRY: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
_BUILTINS_LOADED = False


def _first_line(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def register(kind: str, name: str, description: str | None = None) -> Callable:
    """Decorator: make ``factory`` buildable as ``name`` of ``kind``. Re-registering a name replaces it."""
    if kind not in _REGISTRY:
        _REGISTRY[kind] = {}

    def deco(factory: Callable) -> Callable:
        _REGISTRY[kind][name] = Entry(kind, name, factory, description or _first_line(factory),
                                      getattr(factory, "__module__", "?"))
        return factory

    return deco


def _ensure_builtins() -> None:
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        importlib.import_module("manipred.components")


def kinds() -> list[str]:
    _ensure_builtins()
    return list(_REGISTRY)


def names(kind: str, pattern: str = "*") -> list[str]:
    """Registered names of ``kind`` matching the glob ``pattern``, sorted."""
    _ensure_builtins()
    _check_kind(kind)
    return sorted(n for n in _REGISTRY[kind] if fnmatch.fnmatch(n, pattern))


def entry(kind: str, name: str) -> Entry:
    _ensure_builtins()
    _check_kind(kind)
    try:
        return _REGISTRY[kind][name]
    except KeyError:
        close = difflib.get_close_matches(name, list(_REGISTRY[kind]), n=3, cutoff=0.4)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        known = ", ".join(sorted(_REGISTRY[kind])) or "none"
        raise ConfigError(f"unknown {kind} {name!r}{hint} (registered: {known})") from None


def _check_kind(kind: str) -> None:
    if kind not in _REGISTRY:
        raise ConfigError(f"unknown component kind {kind!r} (kinds: {', '.join(_REGISTRY)})")


def _import_path(path: str) -> Callable:
    module, _, attr = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as e:
        raise ConfigError(f"class_path {path!r} cannot be imported: {e}") from None


def split_spec(kind: str, spec: Any) -> tuple[Callable, dict[str, Any], str]:
    """Resolve ``spec`` to (factory, kwargs, label) without building; checks names and argument names."""
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict):
        raise ConfigError(f"{kind} spec must be a name or a mapping, got {type(spec).__name__}: {spec!r}")
    spec = dict(spec)
    if "class_path" in spec:
        path = spec.pop("class_path")
        kwargs = dict(spec.pop("init_args", None) or {})
        if spec:
            raise ConfigError(f"{kind} {path!r}: unexpected keys {sorted(spec)} beside class_path/init_args")
        factory, label = _import_path(path), path
    elif "name" in spec:
        label = spec.pop("name")
        factory, kwargs = entry(kind, label).factory, spec
    else:
        raise ConfigError(f"{kind} spec needs 'name' (a registered {kind}) or 'class_path', got keys {sorted(spec)}")
    kwargs = {k: v for k, v in kwargs.items() if v is not None}  # None means: the factory's default
    check_kwargs(kind, label, factory, kwargs)
    return factory, coerce_kwargs(kind, label, factory, kwargs), label


_SCALARS = (bool, int, float)


def coerce_kwargs(kind: str, label: str, factory: Callable, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Command-line overrides of a spec (``--model.init_args.encoder.hidden 32``) arrive as strings: turn a
    string into the bool/int/float its parameter is annotated with, or fail naming the argument."""
    try:
        params = inspect.signature(factory, eval_str=True).parameters
    except Exception:  # noqa: BLE001 - no usable annotations: pass values through unchanged
        return kwargs
    out = dict(kwargs)
    for key, value in kwargs.items():
        p = params.get(key)
        if p is None or not isinstance(value, str):
            continue
        ann = p.annotation
        options = [a for a in getattr(ann, "__args__", (ann,)) if a is not type(None)]
        if str in options or not any(a in _SCALARS for a in options):
            continue
        import yaml

        parsed = yaml.safe_load(value)
        if not any(type(parsed) is a or (a is float and type(parsed) is int) for a in options):
            expected = " or ".join(a.__name__ for a in options if a in _SCALARS)
            raise ConfigError(f"{kind} {label!r} argument {key!r}: expected {expected}, got {value!r}")
        out[key] = parsed
    return out


def check_kwargs(kind: str, label: str, factory: Callable, kwargs: dict[str, Any]) -> None:
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return
    params = sig.parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    accepted = [n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    for key in kwargs:
        if key not in accepted:
            close = difflib.get_close_matches(key, accepted, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"{kind} {label!r} has no argument {key!r}{hint} (accepts: {', '.join(accepted) or 'none'})")


def build(kind: str, spec: Any, **extra: Any) -> Any:
    """Build a component from ``spec``; ``extra`` are arguments the framework supplies (e.g. input_dim)."""
    factory, kwargs, label = split_spec(kind, spec)
    kwargs = {**kwargs, **extra}
    try:
        inspect.signature(factory).bind(**kwargs)
    except TypeError as e:
        raise ConfigError(f"{kind} {label!r}: {e}") from None
    except ValueError:
        pass  # no introspectable signature: let the call decide
    return factory(**kwargs)


def describe(kind: str, name: str) -> str:
    return entry(kind, name).description
