"""A sweep spec's trials: the grid product or the seeded random draws, and each trial's readable, unique id."""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import random
from copy import deepcopy
from typing import Any

from manipred.core.io import safe_filename
from manipred.training.sweep.spec import Param, SweepSpec


def _round(x: float) -> float:
    return float(f"{x:.4g}")


def _sample(p: Param, rng: random.Random) -> Any:
    if p.kind == "constant":
        return p.values[0]
    if p.kind == "values":
        return deepcopy(rng.choice(p.values))
    if p.kind == "uniform":
        return _round(rng.uniform(p.low, p.high))
    if p.kind == "log_uniform":
        return _round(math.exp(rng.uniform(math.log(p.low), math.log(p.high))))
    if p.kind == "int_uniform":
        return rng.randint(int(p.low), int(p.high))
    raise AssertionError(p.kind)


def expand(spec: SweepSpec) -> list[dict]:
    """The trials' parameter dicts (dotted key -> value), in order, duplicates removed."""
    if spec.method == "grid":
        combos = [dict(zip([p.key for p in spec.params], vals))
                  for vals in itertools.product(*[p.values for p in spec.params])]
    else:
        rng = random.Random(spec.seed)
        combos = [{p.key: _sample(p, rng) for p in spec.params} for _ in range(spec.n_trials)]
    seen, out = set(), []
    for c in combos:
        h = param_hash(c)
        if h not in seen:
            seen.add(h)
            out.append(deepcopy(c))
    return out


def param_hash(params: dict) -> str:
    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:6]


def short_names(keys: list[str]) -> dict[str, str]:
    """The shortest unique dotted suffix of each key, ``init_args`` left out (``...optimizer.init_args.lr`` -> lr)."""
    parts = {k: [p for p in k.split(".") if p != "init_args"] or k.split(".") for k in keys}
    n = {k: 1 for k in keys}
    while True:
        names = {k: ".".join(parts[k][-n[k]:]) for k in keys}
        clash = [k for k in keys if list(names.values()).count(names[k]) > 1 and n[k] < len(parts[k])]
        if not clash:
            return names
        for k in clash:
            n[k] += 1


def fmt_value(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return ",".join(fmt_value(x) for x in v)
    if isinstance(v, dict):
        return ",".join(f"{k}:{fmt_value(x)}" for k, x in v.items())
    return str(v)


def trial_id(params: dict, shown: dict[str, str]) -> str:
    """``name=value-...-<hash>``: readable from the keys in ``shown`` (key -> short name), unique by the hash."""
    readable = safe_filename("-".join(f"{shown[k]}={fmt_value(v)}" for k, v in params.items() if k in shown),
                             keep="-_.=,+")[:80]
    return f"{readable}-{param_hash(params)}" if readable else f"t-{param_hash(params)}"
