"""What happens in a synthetic clip: grasps (visible before contact), per-action kinematics after contact and
the finger forces that go with them (docs/SYNTH.md and the README's synthetic-data section).

Every motion function is vectorised over ``tau`` (seconds since the touching point, < 0 before it) so the
same function gives the per-frame kinematics and forces and the force log at the glove's own rate.
Displacements are in palm lengths ``P``, rotations in degrees clockwise on screen, forces as a shape in
[0, 1] per finger (order ``FINGERS`` = ring, middle, pointer, thumb) that the subject's force level scales.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ------------------------------------------------------------------------------------------------ vocabularies
MAD_ACTIONS = {
    "cup": ["drink", "pound", "shake", "move", "pour"],
    "stone": ["pound", "move", "play", "grind", "carve"],
    "sponge": ["squeeze", "flip", "wash", "wipe", "scratch"],
    "spoon": ["scoop", "stir", "hit", "eat", "sprinkle"],
    "knife": ["cut", "chop", "poke a hole", "peel", "spread"],
}
HAF_ACTIONS = {
    "cup": ["drink", "move", "pound", "pour", "shake"],
    "fork": ["eat", "poke a hole", "pick", "scratch", "whisk"],
    "knife": ["chop", "cut", "poke a hole", "scratch", "spread"],
    "sponge": ["flip", "scratch", "squeeze", "wash", "wipe"],
}
VOCABULARIES = {"mad": MAD_ACTIONS, "haf": HAF_ACTIONS}
ALL_ACTIONS = {o: sorted({a for v in VOCABULARIES.values() for a in v.get(o, [])}) for o in
               ["cup", "stone", "sponge", "spoon", "knife", "fork"]}

# which prop sets the scene for an object (the same for all its actions, so it is no cue to the action),
# and where it sits relative to the object (px at 320×240)
PROPS = {"cup": ("coaster", (0, 24)), "stone": ("slab", (-8, 14)), "sponge": ("tray", (-6, 4)),
         "spoon": ("bowl", (-78, -4)), "knife": ("board", (-34, 2)), "fork": ("plate", (-80, -2))}


# ------------------------------------------------------------------------------------------------ grasps
@dataclass(frozen=True)
class Grasp:
    flex: tuple            # pointer, middle, ring, pinky at contact
    thumb_flex: float
    thumb_abd: float
    thumb_opp: float
    spread: float
    roll: float
    pitch: float
    yaw: float             # hand direction on screen at contact (deg; 180 = pointing left)
    grip: str              # "wrap" | "pinch" | "palm" | "tips": which part of the hand holds the object
    approach: str          # "side" | "above"


GRASPS = {
    "power_side": Grasp((0.62, 0.66, 0.70, 0.74), 0.45, 30, 0.55, 4, 60, -25, 196, "wrap", "side"),
    "power_above": Grasp((0.55, 0.58, 0.60, 0.62), 0.40, 40, 0.65, 8, 20, -10, 118, "wrap", "above"),
    "pinch": Grasp((0.30, 0.62, 0.85, 0.92), 0.30, 50, 0.55, 6, 88, 0, 190, "pinch", "side"),
    "precision": Grasp((0.32, 0.48, 0.72, 0.85), 0.30, 42, 0.45, 4, 82, -5, 200, "pinch", "side"),
    "index_spine": Grasp((0.05, 0.60, 0.72, 0.80), 0.35, 38, 0.45, 3, 78, 0, 196, "wrap", "side"),
    "palm_flat": Grasp((0.10, 0.10, 0.12, 0.14), 0.10, 40, 0.10, 6, 8, 0, 160, "palm", "above"),
    "palm_spread": Grasp((0.06, 0.06, 0.08, 0.10), 0.05, 62, 0.05, 18, 5, 0, 150, "palm", "above"),
    "fingertips": Grasp((0.62, 0.60, 0.62, 0.66), 0.55, 35, 0.50, 5, 30, 25, 140, "tips", "above"),
    "loose": Grasp((0.38, 0.42, 0.46, 0.50), 0.25, 40, 0.40, 10, 55, -15, 192, "wrap", "side"),
    "blade_down": Grasp((0.66, 0.70, 0.72, 0.76), 0.50, 25, 0.60, 3, 70, -10, 150, "wrap", "above"),
}


@dataclass(frozen=True)
class ActionDef:
    grasp: str
    anchor: tuple          # where the grip lands on the object (object-local px at 320×240)
    attached: bool = True  # the object moves with the hand after contact
    yaw: float = 0.0       # extra wrist angle before contact (subtle cues)
    to_target: float = 0.0  # fraction of the execution spent carrying the object to the prop first


ACTION_DEFS = {
    ("cup", "drink"): ActionDef("power_side", (6, 4), yaw=-22),        # distinct low approach: early cue
    ("cup", "pound"): ActionDef("power_above", (2, -14)),              # from above: early cue
    ("cup", "shake"): ActionDef("power_side", (8, -2)),
    ("cup", "move"): ActionDef("power_side", (8, -2)),
    ("cup", "pour"): ActionDef("power_side", (8, -2), yaw=5),          # nearly the same as move before contact
    ("stone", "pound"): ActionDef("power_above", (2, -12)),
    ("stone", "move"): ActionDef("pinch", (12, 0)),
    ("stone", "play"): ActionDef("loose", (8, 0)),
    ("stone", "grind"): ActionDef("palm_flat", (0, -6)),
    ("stone", "carve"): ActionDef("pinch", (14, -4), yaw=10),
    ("sponge", "squeeze"): ActionDef("power_side", (10, 0)),
    ("sponge", "flip"): ActionDef("pinch", (24, 0)),
    ("sponge", "wash"): ActionDef("palm_spread", (0, -8)),             # spread flat hand from above: early cue
    ("sponge", "wipe"): ActionDef("palm_flat", (0, -8), yaw=12),
    ("sponge", "scratch"): ActionDef("fingertips", (-6, -10), attached=False),
    ("spoon", "scoop"): ActionDef("precision", (22, 0), to_target=0.2),
    ("spoon", "stir"): ActionDef("precision", (22, 0), to_target=0.2),
    ("spoon", "hit"): ActionDef("precision", (27, 0), to_target=0.2),
    ("spoon", "eat"): ActionDef("precision", (22, 0), to_target=0.2),
    ("spoon", "sprinkle"): ActionDef("precision", (22, 0), yaw=4, to_target=0.2),
    ("knife", "cut"): ActionDef("index_spine", (24, 0), to_target=0.15),
    ("knife", "chop"): ActionDef("power_side", (24, 0), yaw=-8, to_target=0.15),
    ("knife", "poke a hole"): ActionDef("blade_down", (24, 0), to_target=0.15),
    ("knife", "peel"): ActionDef("pinch", (20, 0), yaw=8, to_target=0.15),
    ("knife", "spread"): ActionDef("index_spine", (24, 0), yaw=8, to_target=0.15),
    ("knife", "scratch"): ActionDef("index_spine", (24, 0), yaw=-4, to_target=0.15),
    ("fork", "eat"): ActionDef("precision", (22, 0), to_target=0.2),
    ("fork", "poke a hole"): ActionDef("blade_down", (22, 0), to_target=0.2),
    ("fork", "pick"): ActionDef("precision", (22, 0), to_target=0.2),
    ("fork", "scratch"): ActionDef("precision", (22, 0), yaw=-6, to_target=0.2),
    ("fork", "whisk"): ActionDef("precision", (22, 0), yaw=6, to_target=0.2),
}


# ------------------------------------------------------------------------------------------------ helpers
def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def minjerk(x):
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x * x)


def window(u, a, b, ramp):
    return smoothstep((u - a) / ramp) * (1 - smoothstep((u - (b - ramp)) / ramp))


def bump(x, c, w):
    return np.exp(-0.5 * ((x - c) / w) ** 2)


def impacts(tau, f, sigma=0.03):
    """Spikes at the bottoms of strokes (tau = k / f, k >= 1) and the stroke height in [0, 1]."""
    ph = np.maximum(tau, 0) * f
    h = np.abs(np.sin(np.pi * ph)) ** 0.8
    dist = (ph - np.round(ph)) / f
    spike = np.exp(-0.5 * (dist / sigma) ** 2) * (ph > 0.5)
    return h, spike


def W4(r, m, p, t):
    return np.array([r, m, p, t], float)


class Motion:
    def __init__(self, n: int):
        self.d = np.zeros((n, 2))
        self.rot = np.zeros(n)
        self.squeeze = np.zeros(n)
        self.flip = np.zeros(n)
        self.force = np.zeros((n, 4))
        self.stream = np.zeros(n, bool)


def _strokes(m, tau, u, p, f0, amp, w, base=0.3, spike_gain=0.7):
    f = f0 * p["tempo"]
    act = window(u, 0.04, 0.96, 0.08)
    h, spike = impacts(tau, f, 0.025 + 0.01 * p["jit"])
    m.d[:, 1] += -amp * p["A"] * h * act
    m.force[:] = np.outer(base + 0.12 * h * act + spike_gain * spike * act, w)


def motion(obj: str, action: str, tau: np.ndarray, T: float, p: dict) -> Motion:
    """Kinematics and force shape after contact. ``p``: A (amplitude), tempo, phase, jit in [0,1], n2 (1 or 2),
    target (vector to the prop in P), mouth (vector to the top of the frame in P)."""
    tau = np.asarray(tau, float)
    n = len(tau)
    m = Motion(n)
    t = np.maximum(tau, 0.0)
    u = np.clip(t / T, 0, 1)
    A, tempo, ph = p["A"], p["tempo"], p["phase"]
    key = (obj, action)
    frac = ACTION_DEFS[key].to_target
    carry = None
    if frac > 0:  # carry to the prop first (the same for every action of the object)
        c = minjerk(u / frac)
        m.d += np.outer(c, p["target"])
        u = np.clip((u - frac) / (1 - frac), 0, 1)
        t = np.maximum(t - frac * T, 0.0)
        T = T * (1 - frac)
        carry = 0.22 + 0.05 * np.sin(np.pi * c)

    if key == ("cup", "drink"):
        E = window(u, 0.03, 0.97, 0.3)
        tilt = window(u, 0.25, 0.8, 0.2)
        m.d += np.c_[0.8 * A * E, -2.4 * A * E]
        m.rot += 58 * tilt
        m.force[:] = np.outer(0.35 + 0.25 * E + 0.15 * tilt, W4(0.55, 0.75, 0.85, 1.0))
    elif action == "pound":
        _strokes(m, t, u, p, 1.8 if obj == "cup" else 2.2, 1.1 if obj == "cup" else 0.95, W4(0.8, 0.9, 0.85, 1.0))
    elif key == ("cup", "shake"):
        f = 4.6 * tempo
        E = window(u, 0.1, 0.95, 0.12)
        L = window(u, 0.0, 1.0, 0.12)
        s = np.sin(2 * np.pi * f * t + ph)
        m.d += np.c_[0.32 * A * s * E, -1.0 * A * L + 0.1 * A * np.cos(2 * np.pi * f * t) * E]
        m.rot += 9 * s * E
        m.force[:] = np.outer(0.45 + 0.15 * L, W4(0.8, 0.9, 0.9, 1.0))
        m.force += 0.22 * E[:, None] * np.sin(2 * np.pi * f * t[:, None] + ph + np.array([0, 0.3, 0.6, 3.1]))
    elif action == "move":
        s = minjerk((u - 0.08) / 0.7)
        arc = np.sin(np.pi * s)
        dx = -2.4 if obj == "cup" else -2.0
        m.d += np.c_[dx * A * s, -0.8 * A * arc]
        m.force[:] = np.outer(0.26 + 0.14 * arc, W4(0.7, 0.85, 0.9, 1.0))
    elif key == ("cup", "pour"):
        E = window(u, 0.03, 0.97, 0.25)
        tilt = window(u, 0.18, 0.86, 0.22)
        m.d += np.c_[-0.35 * A * E, -1.0 * A * E]
        m.rot += -95 * tilt
        m.stream[:] = tilt > 0.75
        m.force[:] = np.outer(0.3 + 0.12 * E + 0.38 * tilt, W4(0.45, 0.6, 0.75, 1.0))
    elif key == ("stone", "play"):
        E = window(u, 0.05, 0.95, 0.15)
        r = np.sin(2 * np.pi * 0.9 * tempo * t + ph) + 0.6 * np.sin(2 * np.pi * 1.9 * tempo * t + 2 * ph)
        toss = np.abs(np.sin(2 * np.pi * 0.8 * tempo * t + ph))
        m.d += np.c_[0.3 * A * np.sin(2 * np.pi * 0.55 * t) * E, (-0.6 * A - 0.35 * A * toss) * E]
        m.rot += 24 * A * r * E
        irr = 0.5 + 0.25 * np.sin(2 * np.pi * 1.3 * t + ph) + 0.25 * np.sin(2 * np.pi * 2.9 * t + 3 * ph)
        m.force[:] = np.outer(0.15 + 0.2 * irr * E, W4(0.6, 0.8, 0.9, 1.0))
    elif key == ("stone", "grind"):
        f = 0.9 * tempo
        E = window(u, 0.04, 0.96, 0.12)
        a = 2 * np.pi * f * t + ph
        m.d += np.c_[0.38 * A * (np.cos(a) - np.cos(ph)), 0.18 * A * (np.sin(a) - np.sin(ph))] * E[:, None]
        m.force[:] = np.outer(0.78 + 0.08 * np.sin(a) * E, W4(0.9, 0.95, 1.0, 0.8))
    elif key == ("stone", "carve"):
        f = 1.6 * tempo
        q = (t * f) % 1.0
        E = window(u, 0.05, 0.95, 0.1)
        scrape = smoothstep(q / 0.6) * (q < 0.6) + (1 - smoothstep((q - 0.6) / 0.4)) * (q >= 0.6)
        m.d += np.c_[-0.55 * A * scrape * E, -0.25 * A * (q >= 0.6) * np.sin(np.pi * (q - 0.6) / 0.4) * E]
        on = (q < 0.6) * np.sin(np.pi * q / 0.6)
        m.force[:] = np.outer(0.18 + 0.6 * on * E, W4(0.35, 0.55, 1.0, 0.9))
    elif key == ("sponge", "squeeze"):
        s = sum(bump(u, c, 0.065) for c in (0.22, 0.5, 0.78))
        m.d[:, 1] += -0.5 * A * window(u, 0.0, 1.0, 0.1)
        m.squeeze += 0.42 * s
        m.force[:] = np.outer(0.1 + 0.85 * s, W4(0.9, 1.0, 0.95, 1.0))
    elif key == ("sponge", "flip"):
        L = window(u, 0.08, 0.92, 0.2)
        m.flip += smoothstep((u - 0.3) / 0.35)
        m.d += np.c_[-0.35 * A * L, -1.3 * A * L]
        m.rot += -20 * np.sin(np.pi * smoothstep((u - 0.3) / 0.35))
        m.force[:] = np.outer(0.22 + 0.65 * bump(u, 0.47, 0.08), W4(0.3, 0.45, 1.0, 1.0))
    elif key == ("sponge", "wash"):
        f = 0.75 * tempo
        a = 2 * np.pi * f * t + ph
        E = window(u, 0.03, 0.97, 0.12)
        m.d += np.c_[1.1 * A * (np.cos(a) - np.cos(ph)), 0.5 * A * (np.sin(a) - np.sin(ph))] * E[:, None]
        m.force[:] = np.outer(0.5 + 0.07 * np.sin(2 * a) * E, W4(0.8, 0.9, 0.9, 0.6))
    elif key == ("sponge", "wipe"):
        f = 0.8 * tempo
        E = window(u, 0.03, 0.97, 0.12)
        m.d += np.c_[-1.4 * A * np.sin(2 * np.pi * f * t) * E, 0.1 * A * E]
        m.force[:] = np.outer(0.5 + 0.04 * np.cos(4 * np.pi * f * t), W4(0.8, 0.9, 0.9, 0.6))
    elif action == "scratch":
        f = 4.5 * tempo
        E = window(u, 0.04, 0.96, 0.1)
        s = np.sin(2 * np.pi * f * t + ph)
        m.d[:, 0] += 0.2 * A * s * E
        m.rot += 4 * s * E
        m.force[:] = np.outer(0.15 + 0.55 * ((0.5 + 0.5 * s) ** 2) * E, W4(0.5, 0.7, 1.0, 0.35))
    elif action == "eat":
        dip = window(u, 0.0, 0.3, 0.12) if obj == "spoon" else window(u, 0.0, 0.22, 0.08)
        rise = minjerk((u - 0.3) / 0.45)
        m.d += np.c_[0.0 * u, 0.35 * A * dip] + np.outer(rise, p["mouth"] - p["target"])
        m.rot += -25 * smoothstep((u - 0.2) / 0.2) * (1 - 0.5 * rise)
        m.force[:] = np.outer(0.25 + 0.2 * bump(u, 0.15, 0.07), W4(0.3, 0.6, 1.0, 0.9))
    elif key == ("spoon", "scoop"):
        dip = window(u, 0.0, 0.4, 0.15)
        m.d[:, 1] += 0.45 * A * dip - 1.1 * A * smoothstep((u - 0.45) / 0.3)
        m.rot += -38 * smoothstep((u - 0.25) / 0.25)
        m.force[:] = np.outer(0.2 + 0.6 * bump(u, 0.22, 0.08), W4(0.3, 0.6, 1.0, 0.9))
    elif key == ("spoon", "stir"):
        f = 1.25 * tempo
        a = 2 * np.pi * f * t + ph
        E = window(u, 0.0, 0.97, 0.12)
        m.d += np.c_[0.4 * A * (np.cos(a) - np.cos(ph)), 0.15 * A * (np.sin(a) - np.sin(ph)) + 0.25] * E[:, None]
        m.force[:] = np.outer(0.25 + 0.12 * np.sin(2 * a) * E, W4(0.3, 0.6, 1.0, 0.9))
    elif key == ("spoon", "hit"):
        _strokes(m, t, u, p, 2.5, 0.55, W4(0.3, 0.6, 1.0, 0.9), base=0.2, spike_gain=0.75)
    elif key == ("spoon", "sprinkle"):
        L = window(u, 0.0, 1.0, 0.15)
        E = window(u, 0.2, 0.95, 0.12)
        s = np.sin(2 * np.pi * 4.0 * tempo * t + ph)
        m.d += np.c_[0.1 * A * s * E, -0.9 * A * L]
        m.rot += -40 * smoothstep((u - 0.1) / 0.2) + 12 * s * E
        m.force[:] = np.outer(0.2 + 0.12 * (0.5 + 0.5 * s) * E, W4(0.3, 0.6, 1.0, 0.9))
    elif key == ("knife", "cut"):
        f = 1.7 * tempo
        E = window(u, 0.0, 0.96, 0.1)
        s = np.sin(2 * np.pi * f * t + ph)
        m.d += np.c_[0.55 * A * s * E, 0.3 * u]
        m.force[:] = np.outer(0.3 + 0.35 * (0.5 + 0.5 * np.sin(4 * np.pi * f * t + 2 * ph)) * E, W4(0.3, 0.5, 1.0, 0.6))
    elif key == ("knife", "chop"):
        _strokes(m, t, u, p, 2.0, 0.9, W4(0.85, 0.95, 0.8, 1.0))
        m.rot += -8 * m.d[:, 1] / max(1e-6, 0.9 * A)
    elif action == "poke a hole":
        cs = (0.4,) if p["n2"] == 1 else (0.3, 0.66)
        th = sum(bump(u, c, 0.06) for c in cs)
        pre = sum(bump(u, c - 0.12, 0.08) for c in cs)
        m.d[:, 1] += 0.55 * A * th - 0.6 * A * pre
        m.rot += -50 * smoothstep(u / 0.2)  # blade / tines turned down
        m.force[:] = np.outer(0.25 + 0.7 * th, W4(0.8, 0.9, 0.85, 1.0))
    elif key == ("knife", "peel"):
        f = 1.3 * tempo
        q = (t * f) % 1.0
        E = window(u, 0.0, 0.96, 0.1)
        stroke = smoothstep(q / 0.5) * (q < 0.5) + (1 - smoothstep((q - 0.5) / 0.5)) * (q >= 0.5)
        m.d += np.c_[0.35 * A * stroke * E, -0.15 * A * stroke * E - 0.3 * E]
        m.rot += -25 * smoothstep(u / 0.2)
        on = (q < 0.5) * np.sin(np.pi * q / 0.5)
        m.force[:] = np.outer(0.2 + 0.4 * on * E, W4(0.3, 0.4, 0.55, 1.0))
        m.force[:, 3] += 0.2 * on * E
    elif key == ("knife", "spread"):
        f = 0.7 * tempo
        E = window(u, 0.0, 0.96, 0.12)
        m.d += np.c_[1.1 * A * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph)) * E, 0.1 * E]
        m.rot += 10 * E
        m.force[:] = np.outer(0.25 + 0.03 * np.cos(4 * np.pi * f * t), W4(0.5, 0.7, 1.0, 0.6))
    elif key == ("fork", "pick"):
        stab = bump(u, 0.18, 0.06)
        m.d[:, 1] += 0.35 * A * stab - 1.4 * A * smoothstep((u - 0.32) / 0.3)
        m.force[:] = np.outer(0.3 + 0.55 * stab, W4(0.3, 0.6, 1.0, 0.9))
    elif key == ("fork", "whisk"):
        f = 3.0 * tempo
        a = 2 * np.pi * f * t + ph
        E = window(u, 0.0, 0.96, 0.1)
        m.d += np.c_[0.38 * A * (np.cos(a) - np.cos(ph)), 0.14 * A * (np.sin(a) - np.sin(ph))] * E[:, None]
        m.rot += 6 * np.sin(a) * E
        m.force[:] = np.outer(0.3 + 0.2 * (0.5 + 0.5 * np.sin(a)) * E, W4(0.3, 0.6, 1.0, 0.9))
    else:  # pragma: no cover - guarded by ACTION_DEFS
        raise KeyError(key)
    if carry is not None:  # while carrying, a low steady grip
        k = 1 - smoothstep((np.clip(np.maximum(tau, 0) / (T / (1 - frac)), 0, 1) - frac * 0.8) / (frac * 0.4))
        m.force[:] = m.force * (1 - k[:, None]) + np.outer(carry, W4(0.3, 0.6, 1.0, 0.9)) * k[:, None]
    m.force = np.clip(m.force, 0, 1.2)
    return m
