"""The synthetic dataset's presets and their overrides, resolved into one validated configuration dict."""
from __future__ import annotations

import numpy as np

from manipred.core.errors import ConfigError
from manipred.data.synth import actions as A

VERSION = 1
F_MAX = 8.896  # sensor range (2 lbf)

PRESETS: dict[str, dict] = {
    "quickstart": dict(name="synth-quickstart", vocabulary="mad", objects=["cup"], subjects=4, reps=3,
                       width=160, height=120, fps=30.0, frames=(40, 60), unit="newton"),
    "tiny": dict(name="synth-tiny", vocabulary="mad", objects=["cup"], subjects=3, reps=2,
                 width=96, height=72, fps=30.0, frames=(26, 34), unit="newton"),
    "mad": dict(name="synth-mad", vocabulary="mad", objects=None, subjects=5, reps=5,
                width=320, height=240, fps=30.0, frames=(70, 110), unit="newton"),
    "haf": dict(name="synth-haf", vocabulary="haf", objects=None, subjects=5, reps=5,
                width=320, height=240, fps=30.0, frames=(70, 110), unit="volt"),
}
DEFAULTS = dict(actions=None, rate_hz=240.0, mains_hz=50.0, v_in=5.0, c1=1.6, c2=0.05, volt_noise=0.004,
                hum=0.06, workers=2)


def resolve(preset: str = "quickstart", **overrides) -> dict:
    """Preset + overrides -> the full configuration dict (validated)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown synth preset {preset!r} (valid: {', '.join(PRESETS)})")
    cfg = {**DEFAULTS, **PRESETS[preset], "preset": preset}
    valid = sorted(set(cfg) - {"preset"})
    bad = [k for k in overrides if k not in valid]
    if bad:
        raise ConfigError(f"unknown synth override(s) {', '.join(bad)} (valid: {', '.join(valid)})")
    cfg.update(overrides)
    if cfg["vocabulary"] not in A.VOCABULARIES:
        raise ConfigError(f"unknown vocabulary {cfg['vocabulary']!r} (valid: {', '.join(A.VOCABULARIES)})")
    if cfg["actions"] is not None:
        table = {str(o): [str(a) for a in acts] for o, acts in dict(cfg["actions"]).items()}
    else:
        voc = A.VOCABULARIES[cfg["vocabulary"]]
        objs = list(voc) if cfg["objects"] is None else list(cfg["objects"])
        bad = [o for o in objs if o not in voc]
        if bad:
            raise ConfigError(f"unknown object(s) {', '.join(bad)} for vocabulary {cfg['vocabulary']!r} "
                              f"(valid: {', '.join(voc)})")
        table = {o: list(voc[o]) for o in objs}
    for o, acts in table.items():
        if o not in A.ALL_ACTIONS:
            raise ConfigError(f"unknown object {o!r} (valid: {', '.join(A.ALL_ACTIONS)})")
        bad = [a for a in acts if (o, a) not in A.ACTION_DEFS]
        if bad or not acts:
            raise ConfigError(f"unknown action(s) {', '.join(bad) or '(none)'} for {o} "
                              f"(valid: {', '.join(A.ALL_ACTIONS[o])})")
    cfg["actions"] = table
    subs = cfg["subjects"]
    cfg["subjects"] = [f"s{i + 1:02d}" for i in range(int(subs))] if isinstance(subs, (int, np.integer)) \
        else [str(s) for s in subs]
    if not cfg["subjects"]:
        raise ConfigError("subjects: need at least one subject")
    for k in ("reps", "width", "height"):
        cfg[k] = int(cfg[k])
        if cfg[k] < (1 if k == "reps" else 32):
            raise ConfigError(f"{k}: {cfg[k]} is too small")
    lo, hi = (int(x) for x in cfg["frames"])
    if not 12 <= lo <= hi:
        raise ConfigError(f"frames: ({lo}, {hi}) must satisfy 12 <= lo <= hi")
    cfg["frames"] = [lo, hi]
    if cfg["unit"] not in ("newton", "volt"):
        raise ConfigError(f"unit: {cfg['unit']!r} (valid: newton, volt)")
    for k in ("fps", "rate_hz", "mains_hz", "v_in", "c1", "c2", "volt_noise", "hum"):
        cfg[k] = float(cfg[k])
    if cfg["fps"] <= 0 or cfg["rate_hz"] <= 2 * cfg["fps"]:
        raise ConfigError("fps must be > 0 and rate_hz > 2 × fps")
    cfg.pop("objects", None)
    return cfg
