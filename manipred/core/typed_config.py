"""Typed configuration for the Lightning commands: after jsonargparse has parsed a config, every component spec
(``registry.Spec(kind)`` in a signature) is resolved through the registry, and jsonargparse's multi-line errors
become one line with the closest names. Nothing here builds a component or reads data."""
from __future__ import annotations

import difflib
import inspect
import re
from typing import Any, Union

from manipred.core import registry
from manipred.core.registry import plain
from manipred.core.errors import ConfigError


class NamelessSpec(ConfigError):
    """A dotted override (``--data.tracker.h_bins 8``) replaced a short-form spec (``tracker: camshift``) by a
    mapping without its name; ``where`` is the spec's key (the caller re-reads the name the override lost)."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(message)
        self.where = where


def resolve_specs(parser, cfg, prior=None) -> None:
    """Replace, in place, every component spec in ``cfg`` (parsed by ``parser``) by its full resolved form.
    Class groups (``data``) and subclass specs (``model``) are walked through their class's signature, since
    jsonargparse keeps only the plain ``str | dict`` of a postponed ``Spec`` annotation."""
    for group in parser.groups.values():
        cls, dest = getattr(group, "group_class", None), getattr(group, "dest", None)
        if cls is not None and dest and dest in cfg and cfg.get(dest) is not None:
            _resolve_params(cls, cfg[dest], dest, prior)
    for action in parser._actions:
        hint = getattr(action, "_typehint", None)
        if hint is not None and action.dest and action.dest in cfg and cfg.get(action.dest) is not None:
            cfg[action.dest] = _resolve(hint, cfg.get(action.dest), action.dest, prior)


def _resolve(hint: Any, value: Any, where: str, prior=None) -> Any:
    kind = registry.spec_kind(hint)
    if kind is not None:
        value = plain(value)
        if isinstance(value, dict) and not {"name", "class_path"} & set(value):
            before = plain(prior(where)) if prior is not None else None
            if isinstance(before, str):
                value = {"name": before, **value}
            elif isinstance(before, dict):
                value = {**before, **value}
            else:
                raise NamelessSpec(where, f"{where}: {kind} spec needs 'name' (a registered {kind}) or 'class_path', "
                                          f"got keys {sorted(value)}")
        try:
            return registry.resolve(kind, value)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
    args = [a for a in getattr(hint, "__args__", ()) if a is not type(None)]
    origin = getattr(hint, "__origin__", None)
    if origin is dict and len(args) == 2 and isinstance(value, dict):
        return {k: _resolve(args[1], v, f"{where}.{k}", prior) for k, v in value.items()}
    if origin is list and args and isinstance(value, list):
        return [_resolve(args[0], v, f"{where}[{i}]", prior) for i, v in enumerate(value)]
    if origin is Union or type(hint).__name__ == "UnionType":  # Optional[X] / unions: the spec-typed member
        for a in args:
            if registry.spec_kind(a) is not None or getattr(a, "__origin__", None) in (dict, list):
                return _resolve(a, value, where, prior)
    class_path = value.get("class_path") if hasattr(value, "get") else None
    if isinstance(class_path, str) and value.get("init_args") is not None:  # subclass mode (model: class_path ...)
        _resolve_params(_imported(class_path), value["init_args"], f"{where}.init_args", prior)
    return value


def _imported(path: str) -> Any:
    """The object at ``path``, or None (jsonargparse reports an unimportable class_path itself)."""
    try:
        return registry.import_path(path)
    except Exception:  # noqa: BLE001
        return None


def _resolve_params(cls: Any, init_args, where: str, prior=None) -> None:
    try:
        params = inspect.signature(cls, eval_str=True).parameters
    except Exception:  # noqa: BLE001 - no class (None) or unresolvable annotations: nothing typed to resolve
        return
    for key, p in params.items():
        if key in init_args and init_args[key] is not None:
            init_args[key] = _resolve(p.annotation, init_args[key], f"{where}.{key}", prior)


def without_options(args: list[str], prefix: str) -> list[str]:
    """``args`` without the options that start with ``prefix`` (``--data.tracker.``) and their values."""
    out, it = [], iter(args)
    for a in it:
        if not a.startswith(prefix):
            out.append(a)
        elif "=" not in a:
            next(it, None)  # its value
    return out


def lookup(cfg, where: str) -> Any:
    """The value at the dotted path ``where`` of ``cfg`` (Namespaces and dicts), or None."""
    cur = cfg
    for part in where.split("."):
        try:
            cur = cur[part]
        except (KeyError, TypeError, AttributeError):
            return None
    return cur


def _option_keys(parser, cfg) -> list[str]:
    """Every dotted key the parser accepts (with a subclass's ``init_args`` keys when its class_path is known)."""
    out = [a.dest for a in parser._actions if a.dest and a.dest not in ("help", "config", "print_config")]
    for a in parser._actions:
        value = cfg.get(a.dest) if cfg is not None and a.dest in cfg else None
        class_path = value.get("class_path") if hasattr(value, "get") else None
        if isinstance(class_path, str):
            out += [f"{a.dest}.init_args.{p}" for p in _class_params(class_path)]
    return out


def _suggest(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if not close:  # compare the last part with the keys at the same level
        head, _, tail = key.rpartition(".")
        level = [k.rpartition(".")[2] for k in known if k.rpartition(".")[0] == head]
        near = difflib.get_close_matches(tail, level, n=1, cutoff=0.6)
        close = [f"{head}.{near[0]}" if head else near[0]] if near else []
    return f"; did you mean {close[0]!r}?" if close else ""


def _class_params(path: str) -> list[str]:
    obj = _imported(path)
    try:
        if isinstance(obj, type) and hasattr(obj, "__annotations__") and hasattr(obj, "__total__"):  # a TypedDict
            return list(obj.__annotations__)
        return [p for p in inspect.signature(obj).parameters if p not in ("self", "args", "kwargs")]
    except Exception:  # noqa: BLE001 - suggestions are a help, never a second failure
        return []


def explain(parser, error: BaseException, cfg=None, prog: str = "the config") -> str | None:
    """A one-line message, with the closest names, for jsonargparse's error ``error``; None if not recognised."""
    text = str(error)
    m = re.search(r"does not accept nested key '([^']+)'|does not accept options? '([^']+)'|"
                  r"[Uu]nrecognized arguments: (\S+)", text)
    if m:
        key = next(g for g in m.groups() if g).lstrip("-")
        return f"{prog} does not accept option {key!r}{_suggest(key, _option_keys(parser, cfg))}"
    m = re.search(r'Parser key "([^"]+)":', text)
    if not m:
        return None
    key = m.group(1)
    # inside a class (subclass mode) or a TypedDict: a misspelled argument
    opt = re.search(r"Option '([^']+)' is not accepted", text)
    cls = re.search(r"class_path '([^']+)'", text)
    if opt and cls:
        name = opt.group(1).split(".")[0]
        return (f"{key}: {cls.group(1).rpartition('.')[2]} does not accept option {name!r}"
                f"{_suggest(name, _class_params(cls.group(1)))}")
    extra = re.search(r"Unexpected keys: \{'([^']+)'", text)
    if extra:
        sub = re.search(r"Subtypes: \[<class '([^']+)'>", text) or re.search(r"Expected a <class '([^']+)'>", text)
        known = _class_params(sub.group(1)) if sub else []
        return f"{key}: unknown key {extra.group(1)!r}{_suggest(extra.group(1), known)} (keys: {', '.join(known)})"
    got = re.search(r"Given value: (.*)|Got value: (.*)", text)
    value = next((g for g in got.groups() if g), "").strip() if got else None
    choices = re.search(r"Expected a typing\.Literal\[(.*?)\]", text)
    if choices:
        opts = [o.strip().strip("'\"") for o in choices.group(1).split(",")]
        hint = registry.closest(value, opts) if value is not None else ""
        return f"{key}: {value!r} is not one of {', '.join(repr(o) for o in opts)}{hint}"
    expected = re.search(r"Expected a <class '([^']+)'>", text)
    if expected and expected.group(1) != "NoneType" and value is not None:
        return f"{key}: expected {expected.group(1)}, got {value!r}"
    detail = [ln.strip(" -") for ln in text.splitlines()[1:] if ln.strip(" -")
              and not ln.strip().startswith(("Subtypes:", "Errors:", "Given value", "- Expected a <class 'NoneType'>"))
              and "Does not validate against any of the Union subtypes" not in ln]
    return f"{key}: {detail[0]}" if detail else None
