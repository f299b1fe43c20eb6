"""Name -> factory switchboard for every pluggable part (backbone, tracker, encoder, head, baseline, dataset,
decision): ``register(kind, name)`` decorates a factory, ``build(kind, spec)`` makes one from a spec (``Spec``),
``resolve(kind, spec)`` checks a spec against its factory's signature and fills in every default, as the CLI does.
"""
from __future__ import annotations

import difflib
import fnmatch
import functools
import importlib
import inspect
import re
from dataclasses import dataclass
from typing import Annotated, Any, Callable, Literal, Union, get_args, get_origin

from manipred.core.errors import ConfigError

KINDS = ("backbone", "tracker", "encoder", "head", "baseline", "dataset", "decision")


@dataclass(frozen=True)
class Entry:
    kind: str
    name: str
    factory: Callable[..., Any]
    description: str


_REGISTRY: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
_BUILTINS_LOADED = False


def register(kind: str, name: str, description: str | None = None) -> Callable:
    """Decorator: make ``factory`` buildable as ``name`` of ``kind``. Re-registering a name replaces it."""
    _REGISTRY.setdefault(kind, {})

    def deco(factory: Callable) -> Callable:
        first_line = (inspect.getdoc(factory) or "").strip().partition("\n")[0]
        _REGISTRY[kind][name] = Entry(kind, name, factory, description or first_line)
        return factory

    return deco


def _ensure_builtins() -> None:
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        importlib.import_module("manipred.core.components")


def kinds() -> list[str]:
    _ensure_builtins()
    return list(_REGISTRY)


def _entries(kind: str) -> dict[str, Entry]:
    _ensure_builtins()
    if kind not in _REGISTRY:
        raise ConfigError(f"unknown component kind {kind!r} (kinds: {', '.join(_REGISTRY)})")
    return _REGISTRY[kind]


def names(kind: str, pattern: str = "*") -> list[str]:
    return sorted(n for n in _entries(kind) if fnmatch.fnmatch(n, pattern))


def entry(kind: str, name: str) -> Entry:
    known = _entries(kind)
    if name not in known:
        close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.4)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise ConfigError(f"unknown {kind} {name!r}{hint} (registered: {', '.join(sorted(known)) or 'none'})")
    return known[name]


def import_path(path: str) -> Callable:
    module, _, attr = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as e:
        raise ConfigError(f"class_path {path!r} cannot be imported: {e}") from None


@dataclass(frozen=True)
class SpecOf:
    """``Annotated`` marker: the annotated value is a component spec of ``kind`` (see ``Spec``)."""

    kind: str


def Spec(kind: str):  # noqa: N802 - used as a type: ``encoder: Spec("encoder")``
    """The type of a ``kind`` spec in a signature: a name or a mapping (``{name: ..., **args}`` or ``{class_path:
    ..., init_args: {...}}``), parsed by jsonargparse as ``str | dict`` (so dotted overrides such as
    ``--model.init_args.encoder.hidden 32`` merge into it); the CLI then ``resolve``s it before anything is built."""
    return Annotated[Union[str, dict], SpecOf(kind)]


BackboneSpec, TrackerSpec, EncoderSpec, HeadSpec, BaselineSpec, DatasetSpec, DecisionSpec = (
    Spec(k) for k in KINDS)

# Arguments the framework passes when it builds a component (never part of a user's spec).
SUPPLIED: dict[str, frozenset[str]] = {"encoder": frozenset({"input_dim"}),
                                       "head": frozenset({"in_dim", "n_classes", "n_forces"})}


def spec_kind(annotation: Any) -> str | None:
    """``kind`` if ``annotation`` is ``Spec(kind)`` (or ``Optional`` of it), else None."""
    union = get_origin(annotation) is Union or type(annotation).__name__ == "UnionType"
    for a in (annotation, *(get_args(annotation) if union else ())):
        for m in getattr(a, "__metadata__", ()):
            if isinstance(m, SpecOf):
                return m.kind
    return None


def _locate(kind: str, spec: Any) -> tuple[Callable, dict[str, Any], str, bool]:
    """``spec`` -> (factory, given kwargs without the None ones (the factory's default), label, as class_path)."""
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict):
        raise ConfigError(f"{kind} spec must be a name or a mapping, got {type(spec).__name__}: {spec!r}")
    spec = dict(spec)
    if "class_path" in spec:
        path = spec.pop("class_path")
        kwargs = {k: v for k, v in (spec.pop("init_args", None) or {}).items() if v is not None}
        if spec:
            raise ConfigError(f"{kind} {path!r}: unexpected keys {sorted(spec)} beside class_path/init_args")
        return import_path(path), kwargs, path, True
    if "name" in spec:
        label = spec.pop("name")
        if not isinstance(label, str):
            raise ConfigError(f"{kind} name must be a string, got {label!r}")
        return entry(kind, label).factory, {k: v for k, v in spec.items() if v is not None}, label, False
    raise ConfigError(f"{kind} spec needs 'name' (a registered {kind}) or 'class_path', got keys {sorted(spec)}")


def split_spec(kind: str, spec: Any) -> tuple[Callable, dict[str, Any], str]:
    """Resolve ``spec`` to (factory, kwargs, label) without building: names, argument names and types are
    checked against the factory's signature (jsonargparse's), and string values (command-line overrides)
    are converted to the annotated types. ``kwargs`` hold what was given, converted; None means the default."""
    factory, kwargs, label, _ = _locate(kind, spec)
    full = _checked(kind, label, factory, kwargs)
    return factory, {k: full.get(k, v) for k, v in kwargs.items()}, label


def resolve(kind: str, spec: Any) -> dict[str, Any]:
    """``spec`` in full: the same form (``{name: ..., **args}`` or ``{class_path, init_args}``) with every argument
    of the component's signature, defaults included, checked and converted; framework-supplied arguments
    (``SUPPLIED``) stay out. What ``--print_config`` shows and what the checkpoint stores."""
    factory, kwargs, label, as_class_path = _locate(kind, spec)
    full = _checked(kind, label, factory, kwargs, defaults=True)
    return {"class_path": label, "init_args": full} if as_class_path else {"name": label, **full}


def _signature(factory: Callable):
    try:
        return inspect.signature(factory, eval_str=True)
    except Exception:  # noqa: BLE001 - unresolvable annotations: the plain signature
        try:
            return inspect.signature(factory)
        except (TypeError, ValueError):
            return None


@functools.lru_cache(maxsize=None)
def _signature_parser(factory: Callable, skip: frozenset[str]):
    """A jsonargparse parser of ``factory``'s arguments (its signature and annotations), or None if it has none."""
    from jsonargparse import ArgumentParser

    p = ArgumentParser(exit_on_error=False, default_env=False)
    add = p.add_class_arguments if inspect.isclass(factory) else p.add_function_arguments
    try:
        add(factory, skip=set(skip), fail_untyped=False, sub_configs=True)
    except Exception:  # noqa: BLE001 - a signature jsonargparse cannot read: names are still checked
        return None
    return p


def _checked(kind: str, label: str, factory: Callable, kwargs: dict[str, Any], defaults: bool = False) -> dict:
    """``kwargs`` checked (names, types, required arguments) and converted through the factory's signature;
    with ``defaults`` every other argument's default is filled in."""
    check_kwargs(kind, label, factory, kwargs)
    sig = _signature(factory)
    if sig is None:
        return dict(kwargs)
    skip = SUPPLIED.get(kind, frozenset())
    named = {n: p for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
             and n not in skip and n != "self"}
    missing = [n for n, p in named.items() if p.default is p.empty and n not in kwargs]
    if missing:
        raise ConfigError(f"{kind} {label!r} needs argument(s) {', '.join(repr(n) for n in missing)}")
    known = {k: v for k, v in kwargs.items() if k in named}
    extra = {k: v for k, v in kwargs.items() if k not in named}  # taken by **kwargs: passed through unchecked
    parser = _signature_parser(factory, skip)
    if parser is None:
        return dict(kwargs)
    try:
        ns = parser.parse_object(known, defaults=True)
    except Exception as e:  # noqa: BLE001 - jsonargparse's (multi-line) reason, turned into one line
        raise ConfigError(_type_error(kind, label, named, known, e)) from None
    out = {k: v for k, v in plain(ns).items() if k in named and (defaults or k in known)}
    for k, v in out.items():  # specs inside a component's arguments (e.g. a backbone of a tracker)
        sub = spec_kind(named[k].annotation)
        if defaults and sub is not None and v is not None:
            out[k] = resolve(sub, v)
    return {**out, **extra}


def plain(v: Any) -> Any:
    """jsonargparse Namespaces -> dicts, recursively (``__path__`` entries dropped): a spec as the registry
    takes it."""
    from jsonargparse import Namespace

    if isinstance(v, Namespace):
        v = v.as_dict()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items() if k != "__path__"}
    if isinstance(v, list):
        return [plain(x) for x in v]
    return v


def type_text(annotation: Any) -> str:
    """``int``, ``int or None``, ``one of 'a', 'b'``: what a value of ``annotation`` may be, for messages."""
    origin = get_origin(annotation)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(annotation))
    if origin is Union or type(annotation).__name__ == "UnionType":
        return " or ".join(type_text(a) for a in get_args(annotation))
    if annotation is type(None):
        return "None"
    if origin is Annotated:
        return type_text(get_args(annotation)[0])
    return getattr(annotation, "__name__", None) if origin is None and hasattr(annotation, "__name__") \
        else str(annotation).replace("typing.", "")


def literal_choices(annotation: Any) -> list:
    """The values of the ``Literal``(s) in ``annotation`` (also inside ``Optional``/unions)."""
    if get_origin(annotation) is Literal:
        return list(get_args(annotation))
    return [c for a in get_args(annotation) for c in literal_choices(a)]


def closest(value: Any, choices: list, cutoff: float = 0.5) -> str:
    """``; did you mean 'x'?`` for the choice closest to ``value`` (difflib), or ''."""
    close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f"; did you mean {close[0]!r}?" if close else ""


def _type_error(kind: str, label: str, named: dict, given: dict, e: Exception) -> str:
    text = str(e)
    key = next((k for k in re.findall(r'[Kk]ey "([^"]+)"', text) if k.split(".")[0] in named), None)
    top = key.split(".")[0] if key else next((k for k in given if f"'{k}'" in text or f'"{k}"' in text), None)
    if top is None or top not in named:
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        return f"{kind} {label!r}: {' '.join(lines[:3])}"
    ann = named[top].annotation
    value = given.get(top)
    choices = literal_choices(ann)
    hint = closest(value, choices) if choices and isinstance(value, str) else ""
    return f"{kind} {label!r} argument {top!r}: expected {type_text(ann)}, got {value!r}{hint}"


def check_kwargs(kind: str, label: str, factory: Callable, kwargs: dict[str, Any]) -> None:
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    accepted = [n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    for key in kwargs:
        if key not in accepted:
            raise ConfigError(f"{kind} {label!r} has no argument {key!r}{closest(key, accepted, 0.6)} "
                              f"(accepts: {', '.join(accepted) or 'none'})")


def build(kind: str, spec: Any, where: str | None = None, **extra: Any) -> Any:
    """Build a component from ``spec``; ``extra`` are arguments the framework supplies (e.g. input_dim).
    ``where`` is the spec's config key (``model.init_args.encoder``), for messages; a ValueError or TypeError
    of the constructor (a value of the right type that the component rejects) becomes one ConfigError line."""
    factory, given, label = split_spec(kind, spec)
    kwargs = {**given, **extra}
    try:
        inspect.signature(factory).bind(**kwargs)
    except TypeError as e:
        raise ConfigError(f"{where or kind} {label!r}: {e}") from None
    except ValueError:
        pass  # no introspectable signature: let the call decide
    try:
        return construct(where or f"{kind} {label!r}", lambda: factory(**kwargs), non_default(factory, given) or label)
    except ConfigError as e:  # the component's own check ("window must be >= 1"): the key is put in front
        if where and not str(e).startswith((f"{where}:", f"{where} '")):
            raise ConfigError(f"{where}: {e}") from e
        raise


def construct(where: str, call: Callable[[], Any], shown: dict[str, Any] | str) -> Any:
    """``call()``, a component's constructor (every registry build and the optimizer go through here), whose
    ValueError/TypeError (a rejected value: ``lr=-1``) becomes one ConfigError line: ``where`` (the config key),
    the values ``shown`` (those the user set, or the component's name) and the constructor's own message."""
    try:
        return call()
    except (ValueError, TypeError) as e:  # model.init_args.optimizer: lr=-1.0: Invalid learning rate: -1.0
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        reason = lines[0] if lines else type(e).__name__
        values = ", ".join(f"{k}={_short(v)}" for k, v in shown.items()) if isinstance(shown, dict) else shown
        raise ConfigError(f"{where}: {values}: {reason}" if values else f"{where}: {reason}") from e


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def non_default(factory: Callable, kwargs: dict[str, Any]) -> dict[str, Any]:
    """The arguments of ``kwargs`` that differ from ``factory``'s defaults (those a user set on purpose, which
    the messages name; a resolved spec holds every default too)."""
    params = getattr(_signature(factory), "parameters", {})
    return {k: v for k, v in kwargs.items() if not _is_default(params.get(k), v)}


def _is_default(p: inspect.Parameter | None, v: Any) -> bool:
    try:
        return p is not None and p.default is not p.empty and bool(p.default == v)
    except Exception:  # noqa: BLE001 - values without a plain equality (arrays): shown
        return False


def describe(kind: str, name: str) -> str:
    return entry(kind, name).description
