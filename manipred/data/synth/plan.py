"""The clips a configuration defines (subjects × objects × actions × reps) and each subject's style; cheap,
nothing is rendered. Every random draw comes from ``seeded_rng(seed, key, stream)``, so a clip does not depend on
which other clips are generated."""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from manipred.data.synth import render as R
from manipred.data.synth.presets import resolve

# table tops (BGR): grey, blue-grey, dark wood, green felt, white, light wood, slate
TABLES = [(165, 168, 170), (150, 128, 105), (45, 65, 95), (70, 120, 70), (212, 214, 210), (120, 160, 190),
          (95, 90, 85)]


@dataclass
class ClipSpec:
    seq_id: str
    subject: str
    object: str
    action: str
    rep: int
    n_frames: int
    touch_frame: int
    force_offset: float


def seeded_rng(seed: int, key: str, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode()), stream])


def seq_name(subject: str, obj: str, action: str, rep: int) -> str:
    return f"{subject}_{obj}_{action.replace(' ', '-')}_{rep + 1:02d}"


@dataclass
class Subject:
    scale: float
    palm_w: float
    finger_l: float
    skin: tuple
    sleeve: tuple
    table: tuple
    touch_frac: float
    amp: float
    tempo: float
    curve: float
    onset: float
    entry: tuple
    shoulder: tuple
    level: float
    fweights: tuple
    yaw_bias: float
    roll_bias: float
    flex_bias: float
    ramp_frames: float


def subject_style(seed: int, subject: str) -> Subject:
    r = seeded_rng(seed, "subject:" + subject, 0)
    skin = R.SKIN_TONES[int(r.integers(len(R.SKIN_TONES)))]
    return Subject(
        scale=r.uniform(0.85, 1.18), palm_w=r.uniform(0.9, 1.12), finger_l=r.uniform(0.9, 1.1),
        skin=tuple(float(c * r.uniform(0.94, 1.06)) for c in skin),
        sleeve=tuple(float(c) for c in r.uniform(20, 230, 3)),
        table=tuple(float(c) * r.uniform(0.9, 1.1) for c in TABLES[int(r.integers(len(TABLES)))]),
        touch_frac=r.uniform(0.3, 0.48), amp=r.uniform(0.75, 1.3), tempo=r.uniform(0.8, 1.25),
        curve=r.uniform(-0.45, 0.45), onset=r.uniform(0.3, 0.72),
        entry=(r.uniform(0.93, 1.02), r.uniform(0.3, 0.85)), shoulder=(r.uniform(1.15, 1.4), r.uniform(0.95, 1.4)),
        level=r.uniform(2.6, 7.0), fweights=tuple(r.uniform(0.7, 1.3, 4)),
        yaw_bias=r.uniform(-14, 14), roll_bias=r.uniform(-18, 18), flex_bias=r.uniform(-0.08, 0.08),
        ramp_frames=r.uniform(2.5, 5.0))


def plan(preset: str = "quickstart", seed: int = 0, **overrides) -> list[ClipSpec]:
    """The clips a preset with ``overrides`` (as for ``generate``) defines (cheap: nothing is rendered)."""
    return plan_clips(resolve(preset, **overrides), seed)


def plan_clips(cfg: dict, seed: int) -> list[ClipSpec]:
    out = []
    lo, hi = cfg["frames"]
    for subject in cfg["subjects"]:
        sub = subject_style(seed, subject)
        for obj, acts in cfg["actions"].items():
            for action in acts:
                for rep in range(cfg["reps"]):
                    sid = seq_name(subject, obj, action, rep)
                    r = seeded_rng(seed, sid, 0)
                    n = int(r.integers(lo, hi + 1))
                    frac = float(np.clip(sub.touch_frac + r.normal(0, 0.035), 0.22, 0.6))
                    touch = int(np.clip(round(n * frac), 3, n - 4))
                    off = round(float(r.uniform(0.2, 0.6)), 4) if cfg["unit"] == "volt" else 0.0
                    out.append(ClipSpec(sid, subject, obj, action, rep, n, touch, off))
    return out
