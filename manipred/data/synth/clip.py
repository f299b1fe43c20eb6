"""One synthetic clip: scene, the hand's approach and grasp, the per-action motion after contact, the finger
forces, and the rendered frames with their ground-truth hand boxes."""
from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np

from manipred.data.synth import actions as A
from manipred.data.synth import render as R
from manipred.data.synth.plan import ClipSpec, Subject, seeded_rng, subject_style
from manipred.data.synth.presets import F_MAX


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
    out = {f.name: _lerp(getattr(a, f.name), getattr(b, f.name), w) for f in fields(R.HandPose)}
    out["yaw"] = a.yaw + ((b.yaw - a.yaw + 180) % 360 - 180) * w  # the shortest way round
    return R.HandPose(**out)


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
        rng = seeded_rng(seed, spec.seq_id, 1)
        habit = seeded_rng(seed, f"habit:{spec.subject}:{spec.object}:{spec.action}", 0)  # the subject's way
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
        contact = _pose(g, sub, yaw_x, roll_x, 0.0, (0.0, 0.0))
        gp = _grip_point(R.hand_geometry(contact, P, sub.palm_w, sub.finger_l), g.grip)
        anchor = self.obj_pos0 + _rot(np.array(d.anchor, float) * So, self.obj_angle0)
        contact.wrist = anchor - gp
        self.contact, self.anchor = contact, anchor
        self.pre = _pose(g, sub, yaw_x, roll_x, 1.0, contact.wrist)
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

    def forces_at(self, tau: np.ndarray, m: A.Motion | None = None) -> np.ndarray:
        """Newtons (len(tau) × 4, FINGERS order) at times tau (s) relative to the touching point."""
        tau = np.asarray(tau, float)
        if m is None:
            m = A.motion(self.spec.object, self.spec.action, tau, self.T, self.mp)
        ramp = A.smoothstep(tau / self.ramp_s) * (tau >= 0)
        return np.clip(m.force * ramp[:, None] * self.level * self.fw, 0.0, F_MAX)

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
                c, add = self.contact, grip_add[i]
                pose = replace(c, wrist=grip + _rot(rel_w, rot), yaw=c.yaw + rot, flex=np.clip(c.flex + add, 0, 1),
                               thumb_flex=min(1.0, c.thumb_flex + add))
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

