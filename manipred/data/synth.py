"""SynthMAD / SynthHAF: a procedural benchmark of hands manipulating objects, with touching points, hand boxes
and finger forces, written in the schema-1 layout of :mod:`manipred.data.manifest`.

Layout written under ``out``::

    dataset.json, manifest.csv           written last, atomically (a dataset is complete or absent)
    synth.json                           the generation settings (resume refuses a different setting)
    videos/<seq_id>.mp4                  mp4v, n_frames frames
    boxes/<seq_id>.csv                   x0,y0,x1,y1 ground-truth hand box per frame (px)
    forces/<seq_id>.csv                  newton presets: ring,middle,pointer,thumb per frame (noise-free truth)
                                         volt presets: time,ring,middle,pointer,thumb raw glove volts at the
                                         sensor's rate (noise + mains hum; sensor clock, see force_offset)
    forces_true/<seq_id>.csv             volt presets only: the noise-free per-frame newtons
                                         (what ``manifest.read_forces`` should recover)

Every clip is rendered from ``numpy.random.default_rng`` seeded by (seed, seq_id) and each subject's style by
(seed, subject), so resuming, parallelism and subsets of subjects/objects do not change a clip.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from manipred.contract import FINGERS
from manipred.data import glove
from manipred.data import synth_actions as A
from manipred.data import synth_render as R
from manipred.data.manifest import load_dataset, write_dataset
from manipred.errors import ConfigError
from manipred.io import atomic_path, write_json, write_text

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
OVERRIDES_DOC = """overrides (keyword arguments of generate / plan):
    name         dataset name in dataset.json
    vocabulary   "mad" or "haf": the object -> actions table
    objects      list of objects to keep (None: all of the vocabulary)
    actions      {object: [actions]} explicit table (overrides vocabulary/objects)
    subjects     number of subjects (s01, s02, ...) or a list of subject names
    reps         repetitions per subject × action
    width,height frame size in px (content scales with min(width/320, height/240))
    fps          video frame rate
    frames       (lo, hi) inclusive range of clip lengths in frames (touch point at ~30-50% of the clip)
    unit         "newton" (per-frame forces) or "volt" (raw glove log at rate_hz)
    rate_hz      glove sample rate for unit="volt" (default 240)
    mains_hz     mains hum frequency on the raw volts (50 or 60)
    v_in,c1,c2   glove constants (F = 4.448 (c1 V/(v_in - V) - c2))
    volt_noise   sensor noise std in volts;  hum: mains hum amplitude in volts
    workers      processes rendering clips (default 2; 1 = in-process)"""

# table tops (BGR): grey, blue-grey, dark wood, green felt, white, light wood, slate
TABLES = [(165, 168, 170), (150, 128, 105), (45, 65, 95), (70, 120, 70), (212, 214, 210), (120, 160, 190),
          (95, 90, 85)]

# set by generate(): what the last call did (for tests and the CLI)
LAST_RUN: dict = {}


# ------------------------------------------------------------------------------------------------ config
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


def _rng(seed: int, key: str, stream: int) -> np.random.Generator:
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
    r = _rng(seed, "subject:" + subject, 0)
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
    """The clips a preset defines (cheap: nothing is rendered)."""
    return _plan(resolve(preset, **overrides), seed)


def _plan(cfg: dict, seed: int) -> list[ClipSpec]:
    out = []
    lo, hi = cfg["frames"]
    for subject in cfg["subjects"]:
        sub = subject_style(seed, subject)
        for obj, acts in cfg["actions"].items():
            for action in acts:
                for rep in range(cfg["reps"]):
                    sid = seq_name(subject, obj, action, rep)
                    r = _rng(seed, sid, 0)
                    n = int(r.integers(lo, hi + 1))
                    frac = float(np.clip(sub.touch_frac + r.normal(0, 0.035), 0.22, 0.6))
                    touch = int(np.clip(round(n * frac), 3, n - 4))
                    off = round(float(r.uniform(0.2, 0.6)), 4) if cfg["unit"] == "volt" else 0.0
                    out.append(ClipSpec(sid, subject, obj, action, rep, n, touch, off))
    return out


# ------------------------------------------------------------------------------------------------ one clip
def _to_px(cfg: dict, S: float, x320: float, y320: float) -> np.ndarray:
    return np.array([(x320 - 160) * S + cfg["width"] / 2, (y320 - 120) * S + cfg["height"] / 2])


def _grip_point(geom, mode: str) -> np.ndarray:
    palm, pointer, middle, ring, pinky, thumb = [g[2] for g in geom]
    pc = palm.mean(0)
    if mode == "pinch":
        return 0.5 * (pointer[-1] + thumb[-1])
    if mode == "palm":
        return 0.65 * pc + 0.35 * middle[0]
    if mode == "tips":
        return (pointer[-1] + middle[-1] + ring[-1]) / 3
    return (pc + middle[2] + middle[-1] + thumb[-1]) / 4


def _lerp(a, b, w):
    return a + (b - a) * w


def _pose(g: A.Grasp, sub: Subject, extra_yaw: float, extra_roll: float, open_k: float, wrist) -> R.HandPose:
    """The grasp's hand pose; open_k in [0, 1] opens the hand (pre-shape) from the contact posture."""
    flex = np.clip(np.array(g.flex) + sub.flex_bias, 0, 1) * (1 - 0.65 * open_k)
    return R.HandPose(wrist=np.asarray(wrist, float), yaw=g.yaw + sub.yaw_bias + extra_yaw,
                      roll=g.roll + sub.roll_bias + extra_roll, pitch=g.pitch, flex=flex,
                      thumb_flex=g.thumb_flex * (1 - 0.6 * open_k), thumb_abd=g.thumb_abd + 22 * open_k,
                      thumb_opp=g.thumb_opp * (1 - 0.4 * open_k), spread=g.spread + 6 * open_k)


def _blend(a: R.HandPose, b: R.HandPose, w: float) -> R.HandPose:
    def ang(x, y):  # shortest way round
        d = (y - x + 180) % 360 - 180
        return x + d * w
    return R.HandPose(wrist=_lerp(a.wrist, b.wrist, w), yaw=ang(a.yaw, b.yaw), roll=_lerp(a.roll, b.roll, w),
                      pitch=_lerp(a.pitch, b.pitch, w), flex=_lerp(a.flex, b.flex, w),
                      thumb_flex=_lerp(a.thumb_flex, b.thumb_flex, w), thumb_abd=_lerp(a.thumb_abd, b.thumb_abd, w),
                      thumb_opp=_lerp(a.thumb_opp, b.thumb_opp, w), spread=_lerp(a.spread, b.spread, w))


def _rot(v: np.ndarray, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class Clip:
    """Everything about one clip: scene, per-frame poses, forces (newtons), and a force function of time."""

    def __init__(self, spec: ClipSpec, cfg: dict, seed: int):
        self.spec, self.cfg, self.seed = spec, cfg, seed
        W, H = cfg["width"], cfg["height"]
        self.S = S = min(W / 320.0, H / 240.0)
        sub = self.sub = subject_style(seed, spec.subject)
        rng = self.rng = _rng(seed, spec.seq_id, 1)
        habit = _rng(seed, f"habit:{spec.subject}:{spec.object}:{spec.action}", 0)  # the subject's way
        obj, action = spec.object, spec.action
        d = A.ACTION_DEFS[(obj, action)]
        g = A.GRASPS[d.grasp]
        self.P = P = 34.0 * S * sub.scale
        # scene
        base = {"spoon": (186, 158), "fork": (186, 158), "knife": (178, 156)}.get(obj, (150, 150))
        self.obj_pos0 = _to_px(cfg, S, base[0] + rng.uniform(-12, 12), base[1] + rng.uniform(-8, 8))
        self.obj_angle0 = float(rng.uniform(-6, 6)) if obj in ("spoon", "fork", "knife", "sponge") else 0.0
        self.So = So = S * {"spoon": 1.3, "fork": 1.3, "knife": 1.2}.get(obj, 1.0)  # object drawing scale
        self.ostyle = R.object_style(obj, rng)
        self.bg = R.make_background(rng, W, H, sub.table, S)
        pkind, poff = A.PROPS[obj]
        pst = {"col": tuple(float(c) for c in rng.uniform(60, 230, 3)),
               "food": [(40, 120, 230), (60, 170, 210), (60, 60, 150), (90, 200, 120)][int(rng.integers(4))]}
        if pkind == "board":
            pst["col"] = (rng.uniform(90, 120), rng.uniform(150, 180), rng.uniform(190, 220))
        self.prop_pos = self.obj_pos0 + np.array(poff) * S
        R.draw_prop(self.bg, pkind, self.prop_pos, S, pst)
        self.light = R.Lighting(rng, W, H, spec.n_frames)
        # contact pose: wrist so that the grip lands on the anchor
        yaw_x = d.yaw + habit.uniform(-9, 9) + rng.uniform(-5, 5)
        roll_x = habit.uniform(-10, 10) + rng.uniform(-5, 5)
        self.grasp = g
        contact = _pose(g, sub, yaw_x, roll_x, 0.0, (0.0, 0.0))
        gp = _grip_point(R.hand_geometry(contact, P, sub.palm_w, sub.finger_l), g.grip)
        anchor = self.obj_pos0 + _rot(np.array(d.anchor, float) * So, self.obj_angle0)
        contact.wrist = anchor - gp
        self.contact, self.anchor = contact, anchor
        pre = _pose(g, sub, yaw_x, roll_x, 1.0, contact.wrist)
        # approach path: entry -> waypoint (curved) -> contact
        start = np.array([W * (sub.entry[0] + rng.uniform(-0.02, 0.02)), H * (sub.entry[1] + rng.uniform(-0.06, 0.06))])
        way_off = np.array([1.1, -0.15]) if g.approach == "side" else np.array([0.5, -1.25])
        self.way = np.minimum(contact.wrist + way_off * P, [W - 0.5 * P, H])
        self.start = start
        v = self.way - start
        self.ctrl = start + v * 0.5 + np.array([-v[1], v[0]]) * (sub.curve + rng.uniform(-0.12, 0.12))
        aim = anchor - start  # the hand points at the object while it travels
        heading = math.degrees(math.atan2(aim[1], aim[0]))
        self.neutral = R.HandPose(wrist=start, yaw=heading + sub.yaw_bias * 0.5, roll=25 + sub.roll_bias * 0.5,
                                  pitch=0.0, flex=np.full(4, 0.22), thumb_flex=0.2, thumb_abd=35.0, thumb_opp=0.2,
                                  spread=6.0)
        self.pre = pre
        self.lo = np.array([0.1 * W, 0.1 * H])
        self.hi = np.array([W - 0.3 * P, H - 0.2 * P])
        self.onset = float(np.clip(sub.onset + rng.uniform(-0.08, 0.08), 0.15, 0.85))
        # execution parameters
        fps = cfg["fps"]
        self.t_touch = spec.touch_frame / fps
        self.T = (spec.n_frames - spec.touch_frame) / fps
        self.mp = dict(A=sub.amp * habit.uniform(0.8, 1.2) * rng.uniform(0.88, 1.12),
                       tempo=sub.tempo * habit.uniform(0.9, 1.1) * rng.uniform(0.92, 1.08),
                       phase=float(rng.uniform(0, 2 * np.pi)), jit=float(rng.random()),
                       n2=int(rng.integers(1, 3)), target=np.zeros(2), mouth=np.zeros(2))
        if d.to_target > 0:
            tip_local = {"spoon": (-13, 0), "fork": (-20, 0), "knife": (-14, 0)}[obj]
            tip = self.obj_pos0 + _rot(np.array(tip_local, float) * So, self.obj_angle0)
            food = self.prop_pos + (np.array([-30, -1]) * S if obj == "knife" else np.array([-3, -1]) * S)
            self.mp["target"] = (food - tip) / P + np.array([0.0, -0.3])
        self.mp["mouth"] = (np.array([W * 0.55, H * 0.1]) - anchor) / P
        self.level = sub.level * habit.uniform(0.85, 1.15) * rng.uniform(0.9, 1.1)
        self.fw = np.array(sub.fweights) * rng.uniform(0.9, 1.1, 4)
        self.ramp_s = sub.ramp_frames * rng.uniform(0.85, 1.15) / fps
        self.attached = d.attached

    # forces ------------------------------------------------------------------------------------------------
    def forces_at(self, tau: np.ndarray, m: A.Motion | None = None) -> np.ndarray:
        """Newtons (len(tau) × 4, FINGERS order) at times tau (s) relative to the touching point."""
        tau = np.asarray(tau, float)
        if m is None:
            m = A.motion(self.spec.object, self.spec.action, tau, self.T, self.mp)
        ramp = A.smoothstep(tau / self.ramp_s) * (tau >= 0)
        return np.clip(m.force * ramp[:, None] * self.level * self.fw, 0.0, F_MAX)

    # per-frame ---------------------------------------------------------------------------------------------
    def frames(self):
        """Yield (image, box) per frame; sets self.forces (n_frames × 4 newtons)."""
        spec, cfg, S, P, sub = self.spec, self.cfg, self.S, self.P, self.sub
        n, touch = spec.n_frames, spec.touch_frame
        tau = (np.arange(n) - touch) / cfg["fps"]
        m = A.motion(spec.object, spec.action, tau, self.T, self.mp)
        self.forces = F = self.forces_at(tau, m)
        grip_add = np.clip(F.mean(1) / F_MAX, 0, 1) * 0.35 + m.squeeze * 0.4
        rel_w = self.contact.wrist - self.anchor
        rel_o = self.obj_pos0 - self.anchor
        shoulder = np.array([cfg["width"] * sub.shoulder[0], cfg["height"] * sub.shoulder[1]])
        for i in range(n):
            if i < touch:
                u = i / touch
                s = float(A.minjerk(u))
                if s < 0.86:
                    q = s / 0.86
                    wrist = (1 - q) ** 2 * self.start + 2 * (1 - q) * q * self.ctrl + q * q * self.way
                else:
                    q = float(A.smoothstep((s - 0.86) / 0.14))
                    wrist = _lerp(self.way, self.contact.wrist, q)
                wrist = np.minimum(np.maximum(wrist, self.lo), self.hi)  # the hand stays in view
                w_shape = float(A.smoothstep((u - self.onset) / max(0.05, 0.92 - self.onset)))
                w_close = float(A.smoothstep((u - 0.86) / 0.14))
                pose = _blend(_blend(self.neutral, self.pre, w_shape), self.contact, w_close)
                pose.wrist = wrist
                opose = R.ObjPose(self.obj_pos0, self.obj_angle0)
                stream = False
            else:
                grip = self.anchor + m.d[i] * P
                rot = float(m.rot[i])
                c = self.contact
                pose = R.HandPose(wrist=grip + _rot(rel_w, rot), yaw=c.yaw + rot, roll=c.roll, pitch=c.pitch,
                                  flex=np.clip(c.flex + grip_add[i], 0, 1), thumb_flex=min(1.0, c.thumb_flex +
                                                                                            grip_add[i]),
                                  thumb_abd=c.thumb_abd, thumb_opp=c.thumb_opp, spread=c.spread)
                sy = (1 - float(m.squeeze[i])) * math.cos(math.pi * float(m.flip[i]))
                if self.attached:
                    opose = R.ObjPose(grip + _rot(rel_o, rot), self.obj_angle0 + rot, 1 + 0.1 * float(m.squeeze[i]),
                                      sy if abs(sy) > 0.06 else math.copysign(0.06, sy))
                else:
                    opose = R.ObjPose(self.obj_pos0, self.obj_angle0)
                stream = bool(m.stream[i])
            img = self.bg.copy()
            R.draw_object(img, spec.object, opose, self.ostyle, self.So, stream)
            geom = R.hand_geometry(pose, P, sub.palm_w, sub.finger_l)
            R.draw_arm(img, pose.wrist, shoulder, P, sub.skin, sub.sleeve, sub.palm_w)
            R.draw_hand(img, geom, sub.skin, P)
            box = R.hand_box(geom, cfg["width"], cfg["height"])
            yield self.light.apply(img, i), box


# ------------------------------------------------------------------------------------------------ writing
def _csv(header: list[str], data: np.ndarray, fmt: str) -> str:
    lines = [",".join(header)]
    lines += [",".join(fmt % v for v in row) for row in data]
    return "\n".join(lines) + "\n"


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _write(path: Path, text: str) -> None:
    write_text(path, text)
    os.chmod(path, 0o666 & ~_umask())


def clip_files(spec: ClipSpec, cfg: dict) -> dict[str, str]:
    f = {"video": f"videos/{spec.seq_id}.mp4", "forces": f"forces/{spec.seq_id}.csv",
         "boxes": f"boxes/{spec.seq_id}.csv"}
    if cfg["unit"] == "volt":
        f["forces_true"] = f"forces_true/{spec.seq_id}.csv"
    return f


def _complete(root: Path, spec: ClipSpec, cfg: dict) -> bool:
    return all((root / p).is_file() for p in clip_files(spec, cfg).values())


def glove_log(clip: Clip, cfg: dict) -> tuple[np.ndarray, np.ndarray]:
    """(times, volts) of the raw glove log: sensor clock from 0, first video frame at spec.force_offset."""
    spec = clip.spec
    rate = cfg["rate_hz"]
    t_end = spec.force_offset + (spec.n_frames - 1) / cfg["fps"] + 0.3
    times = np.arange(int(math.ceil(t_end * rate)) + 1) / rate
    tau = times - spec.force_offset - clip.t_touch
    F = clip.forces_at(tau)
    v = glove.newtons_to_volts(F, cfg["v_in"], cfg["c1"], cfg["c2"])
    r = _rng(clip.seed, spec.seq_id, 2)
    phase = r.uniform(0, 2 * np.pi, 4)
    hum = cfg["hum"] * r.uniform(0.6, 1.4) * np.sin(2 * np.pi * cfg["mains_hz"] * times[:, None] + phase)
    v = v + hum + r.normal(0, cfg["volt_noise"], v.shape)
    return times, np.clip(v, 1e-4, cfg["v_in"] * 0.999)


def render_clip(root: Path, spec: ClipSpec, cfg: dict, seed: int) -> str:
    """Render and write one clip's files (each atomically; the video last, so it marks completion)."""
    cv2.setNumThreads(1)
    root = Path(root)
    files = clip_files(spec, cfg)
    clip = Clip(spec, cfg, seed)
    W, H = cfg["width"], cfg["height"]
    vpath = root / files["video"]
    vpath.parent.mkdir(parents=True, exist_ok=True)
    tmp = vpath.parent / f".{spec.seq_id}.{os.getpid()}.tmp.mp4"
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), cfg["fps"], (W, H))
    if not writer.isOpened():
        raise RuntimeError(f"{tmp}: cv2.VideoWriter (mp4v) could not be opened")
    boxes = []
    try:
        for img, box in clip.frames():
            writer.write(img)
            boxes.append(box)
        writer.release()
        cap = cv2.VideoCapture(str(tmp))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        if count != spec.n_frames:
            raise RuntimeError(f"{tmp}: wrote {spec.n_frames} frames but reads back {count}")
        _write(root / files["boxes"], _csv(["x0", "y0", "x1", "y1"], np.array(boxes), "%.1f"))
        if cfg["unit"] == "volt":
            times, volts = glove_log(clip, cfg)
            _write(root / files["forces"], _csv(["time", *FINGERS], np.c_[times, volts], "%.6g"))
            _write(root / files["forces_true"], _csv(list(FINGERS), clip.forces, "%.4f"))
        else:
            _write(root / files["forces"], _csv(list(FINGERS), clip.forces, "%.4f"))
        os.replace(tmp, vpath)
    finally:
        if tmp.exists():
            tmp.unlink()
    return spec.seq_id


def _job(args) -> str:
    return render_clip(*args)


def _row(spec: ClipSpec, cfg: dict) -> dict:
    f = clip_files(spec, cfg)
    row = {"seq_id": spec.seq_id, "subject": spec.subject, "object": spec.object, "action": spec.action,
           "video": f["video"], "fps": repr(cfg["fps"]), "n_frames": spec.n_frames,
           "touch_frame": spec.touch_frame, "forces": f["forces"], "boxes": f["boxes"]}
    if cfg["unit"] == "volt":
        row["force_offset"] = repr(spec.force_offset)
    return row


def dataset_info(cfg: dict, seed: int) -> dict:
    volt = cfg["unit"] == "volt"
    return {"name": cfg["name"], "actions": cfg["actions"],
            "forces": {"unit": cfg["unit"], "fingers": list(FINGERS), "rate_hz": cfg["rate_hz"] if volt else None,
                       "glove": {"v_in": cfg["v_in"], "c1": cfg["c1"], "c2": cfg["c2"], "mains_hz": cfg["mains_hz"]}},
            "synth": {"generator": f"manipred.data.synth v{VERSION}", "preset": cfg["preset"], "seed": int(seed),
                      "width": cfg["width"], "height": cfg["height"],
                      "forces_true": "forces_true/{seq_id}.csv" if volt else "forces/{seq_id}.csv"}}


def generate(preset: str = "quickstart", out: str | Path | None = None, seed: int = 0, progress: bool = True,
             **overrides) -> Path:
    """Render a synthetic dataset under ``out`` (default ``data/synth-<preset>``) and return ``out``.

    Resumable: clips whose files are all present are not re-rendered; ``dataset.json`` and ``manifest.csv``
    are written last (atomically). Reusing an ``out`` generated with other settings raises ``ConfigError``.
    Deterministic: the same preset, overrides and seed give byte-identical manifest, forces and boxes.

    """
    workers = int(overrides.pop("workers", DEFAULTS["workers"]))
    cfg = resolve(preset, **overrides)
    cfg.pop("workers", None)
    root = Path(out) if out is not None else Path("data") / f"synth-{preset}"
    root.mkdir(parents=True, exist_ok=True)
    settings = {"generator": VERSION, "seed": int(seed), "config": cfg}
    sj = root / "synth.json"
    if sj.is_file():
        try:
            old = json.loads(sj.read_text())
        except json.JSONDecodeError:
            old = None
        if old != json.loads(json.dumps(settings)):
            raise ConfigError(f"{root} holds a synthetic dataset made with other settings ({sj}); "
                              f"use another output directory or delete it")
    else:
        write_json(sj, settings)
    specs = _plan(cfg, seed)
    todo = [s for s in specs if not _complete(root, s, cfg)]
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"synth {preset}", unit="clip",
               disable=not progress or not sys.stderr.isatty())
    rendered = []
    jobs = [(root, s, cfg, seed) for s in todo]
    workers = max(1, min(workers, len(todo), os.cpu_count() or 1))
    if workers > 1:
        # forkserver: a fork of a process that already runs torch/OpenCV thread pools can deadlock in the child
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(workers) as pool:
            for sid in pool.imap_unordered(_job, jobs, chunksize=1):
                rendered.append(sid)
                bar.update(1)
    else:
        for j in jobs:
            rendered.append(_job(j))
            bar.update(1)
    bar.close()
    write_dataset(root, dataset_info(cfg, seed), [_row(s, cfg) for s in specs])
    for name in ("synth.json", "dataset.json", "manifest.csv"):
        os.chmod(root / name, 0o666 & ~_umask())
    LAST_RUN.clear()
    LAST_RUN.update(root=root, rendered=sorted(rendered), skipped=len(specs) - len(todo),
                    frames=sum(s.n_frames for s in specs if s.seq_id in set(rendered)))
    return root


generate.__doc__ += "\n    " + OVERRIDES_DOC.replace("\n", "\n    ")
plan.__doc__ += "\n    " + OVERRIDES_DOC.replace("\n", "\n    ")


# ------------------------------------------------------------------------------------------------ preview
def _read_frames(path: Path, want: list[int]) -> dict[int, np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out, i, last = {}, 0, max(want)
    while i <= last:
        ok, fr = cap.read()
        if not ok:
            break
        if i in want:
            out[i] = fr
        i += 1
    cap.release()
    return out


def preview(root: str | Path, out_png: str | Path, per_row: int = 5, cell_width: int = 160,
            boxes: bool = False, quantize: int = 0) -> Path:
    """Contact sheet: one row per object/action (subjects cycle over the rows), ``per_row`` frames each:
    before contact, at the touching point (marked "T") and after; frame numbers in the corner. ``boxes``
    draws the ground-truth hand box; ``quantize`` (e.g. 16) coarsens colours for a smaller PNG.
    Returns ``out_png``."""
    ds = load_dataset(root, check_files=False)
    by_class: dict[str, list] = {}
    for r in ds.records:
        by_class.setdefault(r.label, []).append(r)
    subjects = sorted({r.subject for r in ds.records})
    rows = []
    per_row = max(2, int(per_row))
    for ci, name in enumerate(ds.class_names):
        recs = by_class.get(name)
        if not recs:
            continue
        want_sub = subjects[ci % len(subjects)]
        rec = next((r for r in recs if r.subject == want_sub), recs[0])
        n, t = rec.n_frames, rec.touch_frame
        k_pre = (per_row - 1) // 2
        idx = [int(round(t * (j + 1) / (k_pre + 1) * 0.92)) for j in range(k_pre)] + [t]
        k_post = per_row - len(idx)
        idx += [int(round(t + (n - 1 - t) * (j + 1) / k_post)) for j in range(k_post)]
        frames = _read_frames(rec.video, idx)
        bx = None
        if boxes and rec.boxes is not None:
            from manipred.data.manifest import read_boxes
            bx = read_boxes(rec)
        cells = []
        for j in idx:
            fr = frames.get(j)
            if fr is None:
                fr = np.zeros((ds.info.get("synth", {}).get("height", 120), ds.info.get("synth", {}).get("width", 160),
                               3), np.uint8)
            if bx is not None:
                x0, y0, x1, y1 = (int(v) for v in bx[j])
                cv2.rectangle(fr, (x0, y0), (x1, y1), (0, 255, 0), 1)
            h = int(round(fr.shape[0] * cell_width / fr.shape[1]))
            c = cv2.resize(fr, (cell_width, h), interpolation=cv2.INTER_AREA)
            if quantize > 1:
                c = cv2.GaussianBlur(c, (3, 3), 0)
            lab = f"{j}" + (" T" if j == t else "")
            cv2.putText(c, lab, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 2, cv2.LINE_AA)
            cv2.putText(c, lab, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            cells.append(c)
        row = np.concatenate([np.pad(c, ((1, 1), (1, 1), (0, 0)), constant_values=255) for c in cells], 1)
        label = np.full((16, row.shape[1], 3), 255, np.uint8)
        cv2.putText(label, f"{name}  ({rec.subject}, {rec.seq_id})", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, row], 0))
    if not rows:
        raise ConfigError(f"{root}: no sequences to preview")
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255)
                            for r in rows], 0)
    if quantize > 1:  # fewer colour levels: the sensor noise makes PNGs large
        sheet = (sheet // quantize) * quantize + quantize // 2
    out_png = Path(out_png)
    with atomic_path(out_png, suffix=".png") as tmp:
        ok, buf = cv2.imencode(".png", sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        tmp.write_bytes(buf.tobytes())
    os.chmod(out_png, 0o666 & ~_umask())
    return out_png
