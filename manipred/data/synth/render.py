"""Drawing for the synthetic benchmark: background with clutter and lighting, an articulated 3-D hand
(forward kinematics, orthographic projection, painter's order), and the objects (cup, stone, sponge, spoon,
knife, fork) with their static props. Pure OpenCV/numpy; every size is given at 320×240 and scaled by ``S``.

Image coordinates: x right, y down, depth z into the screen (larger = farther, drawn first).
Hand-local coordinates (palm length = 1): x from the wrist towards the knuckles, y towards the thumb,
z the palm normal (the side fingers curl to).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

AA = cv2.LINE_AA
SHIFT = 4                      # sub-pixel bits for cv2 drawing
ONE = float(1 << SHIFT)

# ------------------------------------------------------------------------------------------------ hand model
# hand fingers in drawing order pointer, middle, ring, pinky (the glove's FINGERS order is ring, middle,
# pointer, thumb; forces are computed per glove finger in manipred.data.synth.actions)
FINGER_Y = np.array([0.33, 0.11, -0.11, -0.31])
FINGER_LEN = np.array([0.90, 1.00, 0.94, 0.74])
FINGER_R = np.array([0.105, 0.11, 0.10, 0.085])
FINGER_SPLAY = np.array([1.0, 0.3, -0.4, -1.0])          # × spread (deg) per finger
SEG = np.array([0.47, 0.30, 0.23])
JOINT_MAX = np.radians([80.0, 100.0, 65.0])
THUMB_SEG = np.array([0.36, 0.30, 0.26])
THUMB_MAX = np.radians([25.0, 45.0, 60.0])
PALM = np.array([[0.0, 0.34], [0.30, 0.47], [0.62, 0.47], [1.0, 0.43], [1.02, 0.0], [1.0, -0.41],
                 [0.55, -0.44], [0.0, -0.34]])


@dataclass
class HandPose:
    wrist: np.ndarray            # (2,) px
    yaw: float                   # deg, direction of the hand's x axis in the image
    roll: float                  # deg about the hand's x axis (0: back of the hand faces the camera)
    pitch: float                 # deg about the hand's y axis (fingers towards/away from the camera)
    flex: np.ndarray             # (4,) pointer, middle, ring, pinky in [0, 1]
    thumb_flex: float
    thumb_abd: float             # deg, thumb direction in the palm plane away from x towards y
    thumb_opp: float             # 0..1, thumb rotated towards the palm side
    spread: float                # deg


def rotation(yaw: float, roll: float, pitch: float) -> np.ndarray:
    y, r, p = np.radians([yaw, roll, pitch])
    cz, sz, cx, sx, cy, sy = np.cos(y), np.sin(y), np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    Rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]])
    return Rz @ Rx @ Ry


def _chain(base: np.ndarray, d: np.ndarray, b: np.ndarray, lengths: np.ndarray, angles: np.ndarray) -> np.ndarray:
    pts = [base]
    alpha = 0.0
    for L, a in zip(lengths, angles):
        alpha += a
        pts.append(pts[-1] + L * (d * np.cos(alpha) + b * np.sin(alpha)))
    return np.array(pts)


def hand_geometry(pose: HandPose, P: float, palm_w: float = 1.0, finger_l: float = 1.0):
    """Projected parts: list of (depth, name, points px (k,2), radii px (k,)); palm is a polygon."""
    R = rotation(pose.yaw, pose.roll, pose.pitch)
    parts = []
    for i in range(4):
        s = np.radians(FINGER_SPLAY[i] * pose.spread)
        d = np.array([np.cos(s), np.sin(s), 0.0])
        base = np.array([1.0 if i in (1, 2) else 0.97, FINGER_Y[i] * palm_w, 0.0])
        pts = _chain(base, d, np.array([0, 0, 1.0]), SEG * FINGER_LEN[i] * finger_l, pose.flex[i] * JOINT_MAX)
        parts.append(("finger", pts, FINGER_R[i] * np.ones(len(pts))))
    a = np.radians(pose.thumb_abd)
    o = min(1.0, max(0.0, pose.thumb_opp)) * np.pi / 2.4
    d0 = np.array([np.cos(a), np.sin(a), 0.0])
    d = d0 * np.cos(o) + np.array([0, 0, 1.0]) * np.sin(o)
    braw = np.array([0.0, -0.6, 0.8])
    b = braw - braw.dot(d) * d
    b /= np.linalg.norm(b)
    tb = np.array([0.16, 0.36 * palm_w, 0.04])
    tpts = _chain(tb, d, b, THUMB_SEG * finger_l, pose.thumb_flex * THUMB_MAX)
    parts.append(("thumb", tpts, np.array([0.15, 0.13, 0.12, 0.115])))
    pal = np.c_[PALM[:, 0], PALM[:, 1] * palm_w, np.zeros(len(PALM))] @ R.T
    out = [(float(pal[:, 2].mean()), "palm", pose.wrist + P * pal[:, :2], None)]
    for name, pts, rad in parts:
        q = pts @ R.T
        out.append((float(q[1:, 2].mean()), name, pose.wrist + P * q[:, :2], P * rad))
    return out


def hand_box(geom, W: int, H: int) -> np.ndarray:
    """The box around every part's points and radii, clipped to the image."""
    p = np.concatenate([pts for _, _, pts, _ in geom])
    r = np.concatenate([np.zeros(len(pts)) if rad is None else rad for _, _, pts, rad in geom])[:, None]
    box = np.r_[(p - r).min(0), (p + r).max(0)]
    return np.minimum(np.maximum(box, 0.0), np.array([W - 1, H - 1, W - 1, H - 1], float))


def _ip(p: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(p) * ONE).astype(np.int32)


def _shade(col, k: float):
    return tuple(min(255.0, max(0.0, float(c) * k)) for c in col)


def draw_arm(img, wrist, shoulder, P, skin, sleeve, palm_w=1.0):
    v = shoulder - wrist
    L = np.linalg.norm(v) + 1e-6
    u = v / L
    n = np.array([-u[1], u[0]])
    w0, w1 = 0.36 * P * palm_w, 0.62 * P * palm_w
    cuff = wrist + u * min(1.6 * P, 0.5 * L)
    wc = w0 + (w1 - w0) * 0.25
    fore = np.array([wrist + n * w0, cuff + n * wc, cuff - n * wc, wrist - n * w0])
    sl = np.array([cuff + n * wc * 1.15, shoulder + n * w1 * 1.2, shoulder - n * w1 * 1.2, cuff - n * wc * 1.15])
    _poly(img, fore, _shade(skin, 0.92))
    _poly(img, sl, sleeve, _shade(sleeve, 0.6), max(1, int(P * 0.04)))


def draw_hand(img, geom, skin, P):
    outline = _shade(skin, 0.62)
    lw = max(1, int(round(P * 0.035)))
    for depth, name, pts, rad in sorted(geom, key=lambda g: -g[0]):
        k = min(1.08, max(0.8, 1.0 - 0.12 * depth))
        col = _shade(skin, k)
        if name == "palm":
            hull = cv2.convexHull(_ip(pts))
            cv2.fillPoly(img, [hull], col, AA, SHIFT)
            cv2.polylines(img, [hull], True, outline, lw, AA, SHIFT)
            continue
        ip = _ip(pts)
        for c, least, extra in ((outline, 2, 2 * lw), (col, 1, 0)):  # the outline first, then the finger over it
            for j in range(len(pts) - 1):
                cv2.line(img, tuple(ip[j]), tuple(ip[j + 1]), c, max(least, int(round(2 * rad[j] + extra))), AA, SHIFT)
        # knuckle creases and a fingernail hint
        for j in range(1, len(pts) - 1):
            cv2.circle(img, tuple(ip[j]), max(1, int(rad[j] * 0.35)) << SHIFT, _shade(skin, 0.8), -1, AA, SHIFT)
        cv2.circle(img, tuple(_ip(pts[-1])), max(1, int(rad[-1] * 0.55)) << SHIFT, _shade(skin, 1.12), -1, AA, SHIFT)


# ------------------------------------------------------------------------------------------------ objects
@cache
def _ellipse(cx, cy, ax, ay, n=20, a0=0.0, a1=2 * np.pi):
    """Points on an ellipse arc (kept: the same few shapes are drawn on every frame; callers do not modify them)."""
    t = np.linspace(a0, a1, n)
    return np.column_stack([cx + ax * np.cos(t), cy + ay * np.sin(t)])


@dataclass
class ObjPose:
    pos: np.ndarray          # (2,) px
    angle: float = 0.0       # deg (clockwise on screen)
    sx: float = 1.0
    sy: float = 1.0          # squeeze/flip (negative = flipped)


def _tf(pose: ObjPose, S: float, pts: np.ndarray) -> np.ndarray:
    a = np.radians(pose.angle)
    c, s = np.cos(a), np.sin(a)
    q = np.asarray(pts, float) * np.array([pose.sx, pose.sy]) * S
    return pose.pos + q @ np.array([[c, s], [-s, c]])


def _poly(img, pts, col, outline=None, lw=1):
    ip = _ip(pts)
    cv2.fillPoly(img, [ip], col, AA, SHIFT)
    if outline is not None:
        cv2.polylines(img, [ip], True, outline, lw, AA, SHIFT)


def object_style(kind: str, rng: np.random.Generator) -> dict:
    """Per-clip appearance of an object (colour, stone outline, sponge pores...)."""
    st: dict = {}
    if kind == "cup":
        pal = [(40, 40, 190), (170, 90, 30), (235, 235, 235), (60, 150, 60), (30, 140, 220), (120, 60, 120)]
        st["col"] = pal[rng.integers(len(pal))]
        st["fill"] = (20, 45, 75) if rng.random() < 0.6 else (200, 210, 225)
    elif kind == "stone":
        n = 14
        r = 1 + 0.16 * np.convolve(rng.normal(size=n + 4), np.ones(3) / 3, "same")[2:-2]
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        st["pts"] = np.c_[23 * r * np.cos(t), 16 * r * np.sin(t)]
        g = rng.uniform(95, 150)
        st["col"] = (g * rng.uniform(0.85, 1.0), g * rng.uniform(0.9, 1.05), g * rng.uniform(0.95, 1.1))
        st["specks"] = np.c_[rng.uniform(-12, 12, 8), rng.uniform(-7, 7, 8)]
    elif kind == "sponge":
        st["col"] = (40, rng.uniform(190, 220), rng.uniform(225, 250))
        st["top"] = (60, rng.uniform(120, 150), 40) if rng.random() < 0.7 else (150, 80, 40)
        st["pores"] = np.c_[rng.uniform(-23, 23, 14), rng.uniform(-1, 11, 14)]
    elif kind in ("spoon", "fork", "knife"):
        m = rng.uniform(165, 205)
        st["col"] = (m, m, m * 1.04)
        st["handle"] = [(35, 55, 95), (30, 30, 30), (60, 60, 170), (m, m, m)][rng.integers(4)]
    return st


def draw_object(img, kind: str, pose: ObjPose, st: dict, S: float, stream: bool = False):
    lw = max(1, int(round(S)))
    col, dark = st["col"], _shade(st["col"], 0.5)
    if kind == "cup":
        dark = _shade(col, 0.6)
        handle = _ellipse(-21, 0, 9, 12, 16, np.pi * 0.5, np.pi * 1.5)
        cv2.polylines(img, [_ip(_tf(pose, S, handle))], False, dark, max(2, int(6.5 * S)), AA, SHIFT)
        cv2.polylines(img, [_ip(_tf(pose, S, handle))], False, col, max(1, int(4 * S)), AA, SHIFT)
        body = np.array([[-19, -24], [19, -24], [15, 24], [-15, 24]], float)
        bottom = _ellipse(0, 24, 15, 3.5, 12, 0, np.pi)
        _poly(img, _tf(pose, S, np.r_[body[:2], bottom]), col, dark, lw)
        _poly(img, _tf(pose, S, np.array([[8, -22], [13, -22], [10, 22], [6, 22]])), _shade(col, 1.25))
        _poly(img, _tf(pose, S, _ellipse(0, -24, 19, 5, 20)), _shade(col, 0.85), dark, lw)
        _poly(img, _tf(pose, S, _ellipse(0, -23.5, 16, 3.6, 20)), st["fill"])
        if stream:
            a = _tf(pose, S, np.array([[-19, -24]]))[0]
            pts = np.array([a, a + [-2 * S, 30 * S], a + [1 * S, 70 * S], a + [4 * S, 70 * S], a + [3 * S, 30 * S],
                            a + [2 * S, 0]])
            _poly(img, pts, st["fill"])
    elif kind == "stone":
        _poly(img, _tf(pose, S, st["pts"]), col, _shade(col, 0.55), lw)
        _poly(img, _tf(pose, S, _ellipse(-5, -5, 7, 3.5, 10)), _shade(col, 1.3))
        for p in _tf(pose, S, st["specks"]):
            cv2.circle(img, tuple(_ip(p)), max(1, int(1.2 * S)) << SHIFT, _shade(col, 0.7), -1, AA, SHIFT)
    elif kind == "sponge":
        # bottom (soft) layer at local y in [-2, 13], scrub layer at y in [-13, -2]; a flip (sy < 0) swaps them
        soft = np.array([[-26, -2], [26, -2], [26, 13], [-26, 13]], float)
        scrub = np.array([[-26, -13], [26, -13], [26, -2], [-26, -2]], float)
        _poly(img, _tf(pose, S, soft), col, _shade(col, 0.6), lw)
        _poly(img, _tf(pose, S, scrub), st["top"], _shade(st["top"], 0.6), lw)
        for p in _tf(pose, S, st["pores"]):
            cv2.circle(img, tuple(_ip(p)), max(1, int(1.3 * S * min(1, abs(pose.sy) + 0.3))) << SHIFT,
                       _shade(col, 0.72), -1, AA, SHIFT)
    elif kind == "spoon":
        _poly(img, _tf(pose, S, np.array([[-3, -1.5], [36, -3], [37, 0], [36, 3], [-3, 1.5]])), st["handle"], dark, lw)
        _poly(img, _tf(pose, S, _ellipse(-13, 0, 12, 8, 20)), col, dark, lw)
        _poly(img, _tf(pose, S, _ellipse(-13.5, 0.8, 8, 5, 14)), _shade(col, 0.8))
    elif kind == "fork":
        _poly(img, _tf(pose, S, np.array([[0, -1.5], [36, -3], [37, 0], [36, 3], [0, 1.5]])), st["handle"], dark, lw)
        _poly(img, _tf(pose, S, np.array([[-12, -6], [0, -2], [0, 2], [-12, 6]])), col, dark, lw)
        for y in (-5, -1.7, 1.7, 5):
            a, b = _tf(pose, S, np.array([[-12, y], [-29, y * 1.05]]))
            cv2.line(img, tuple(_ip(a)), tuple(_ip(b)), dark, max(1, int(2.4 * S)), AA, SHIFT)
            cv2.line(img, tuple(_ip(a)), tuple(_ip(b)), col, max(1, int(1.4 * S)), AA, SHIFT)
    elif kind == "knife":
        h = st["handle"] if st["handle"] != col else (35, 55, 95)
        _poly(img, _tf(pose, S, np.array([[8, -4], [36, -4.5], [38, 0], [36, 4.5], [8, 4]])), h, _shade(h, 0.5), lw)
        _poly(img, _tf(pose, S, np.array([[8, -4.5], [-30, -5], [-40, 1], [8, 4.5]])), col, dark, lw)
        a, b = _tf(pose, S, np.array([[8, 3.3], [-38, 0.9]]))
        cv2.line(img, tuple(_ip(a)), tuple(_ip(b)), _shade(col, 1.2), max(1, int(S)), AA, SHIFT)
        for x in (16, 28):
            cv2.circle(img, tuple(_ip(_tf(pose, S, np.array([[x, 0]]))[0])), max(1, int(1.2 * S)) << SHIFT,
                       (200, 200, 200), -1, AA, SHIFT)


def draw_prop(img, kind: str, pos: np.ndarray, S: float, st: dict):
    """Static props that set the scene per object type (the same for all of an object's actions)."""
    lw = max(1, int(round(S)))
    p = ObjPose(np.asarray(pos, float))
    col, food = st["col"], st["food"]
    if kind == "bowl":
        _poly(img, _tf(p, S, _ellipse(0, 0, 30, 18, 16, 0, np.pi)), _shade(col, 0.85), _shade(col, 0.5), lw)
        _poly(img, _tf(p, S, _ellipse(0, 0, 30, 8, 24)), col, _shade(col, 0.55), lw)
        _poly(img, _tf(p, S, _ellipse(0, 0.5, 25, 5.5, 20)), food)
    elif kind == "board":
        _poly(img, _tf(p, S, np.array([[-62, -16], [62, -16], [66, 16], [-66, 16]])), col, _shade(col, 0.6), lw)
        _poly(img, _tf(p, S, _ellipse(-30, -1, 16, 7, 18)), food, _shade(food, 0.6), lw)
    elif kind == "plate":
        _poly(img, _tf(p, S, _ellipse(0, 0, 34, 12, 24)), col, _shade(col, 0.7), lw)
        _poly(img, _tf(p, S, _ellipse(0, 0, 24, 8, 20)), _shade(col, 0.93))
        _poly(img, _tf(p, S, _ellipse(-3, -1, 11, 4.5, 14)), food, _shade(food, 0.6), lw)
    elif kind == "slab":
        _poly(img, _tf(p, S, np.array([[-44, -9], [44, -9], [48, 10], [-48, 10]])), col, _shade(col, 0.6), lw)
    elif kind == "coaster":
        _poly(img, _tf(p, S, _ellipse(0, 0, 26, 6, 20)), col, _shade(col, 0.6), lw)
    elif kind == "tray":
        _poly(img, _tf(p, S, np.array([[-50, -11], [50, -11], [54, 12], [-54, 12]])), col, _shade(col, 0.6), lw)


# ------------------------------------------------------------------------------------------------ background
SKIN_TONES = [(150, 180, 228), (125, 160, 212), (100, 140, 195), (80, 118, 170), (60, 88, 132), (112, 150, 186)]


def make_background(rng: np.random.Generator, W: int, H: int, table_tone: tuple, S: float) -> np.ndarray:
    """Wall + textured table + clutter (and now and then a skin-coloured distractor)."""
    horizon = int(H * rng.uniform(0.26, 0.38))
    img = np.empty((H, W, 3), np.float32)
    img[:horizon] = np.array([rng.uniform(120, 220), rng.uniform(120, 220), rng.uniform(120, 220)])
    img[horizon:] = np.array(table_tone) * rng.uniform(0.9, 1.1, 3)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    blot = cv2.resize(rng.normal(0, 1, (max(2, H // 20), max(2, W // 20))).astype(np.float32), (W, H),
                      interpolation=cv2.INTER_CUBIC)
    grain = np.sin(yy * (0.6 / S) + 1.5 * blot + xx * rng.uniform(-0.02, 0.02)) * rng.uniform(2, 6)
    img += (blot * rng.uniform(4, 10))[..., None]
    img[horizon:] += grain[horizon:, :, None]
    img[horizon - max(1, int(2 * S)):horizon + max(1, int(S))] *= 0.7
    img = np.clip(img, 0, 255).astype(np.uint8)
    # clutter on the wall and at the table's far edges (books, bottles, boxes), never under the work area
    for _ in range(int(rng.integers(3, 8))):
        col = tuple(float(c) for c in rng.uniform(20, 240, 3))
        shape = rng.integers(3)
        if rng.random() < 0.5:
            cx, cy = rng.uniform(0, W), rng.uniform(0, horizon)
        else:
            cx = rng.uniform(0, 0.14 * W) if rng.random() < 0.5 else rng.uniform(0.86 * W, W)
            cy = rng.uniform(horizon, H * 0.55)
        w, h = rng.uniform(8, 30) * S, rng.uniform(8, 34) * S
        if shape == 0:
            pts = np.array([[cx - w, cy - h], [cx + w, cy - h], [cx + w, cy + h], [cx - w, cy + h]])
            _poly(img, pts, col, _shade(col, 0.6), max(1, int(S)))
        elif shape == 1:
            cv2.ellipse(img, (int(cx), int(cy)), (int(w), int(h * 0.6)), float(rng.uniform(0, 180)), 0, 360, col,
                        -1, AA)
        else:
            for k in range(int(rng.integers(2, 5))):
                y = cy + k * 5 * S
                cv2.line(img, (int(cx - w), int(y)), (int(cx + w), int(y + rng.uniform(-3, 3))), col,
                         max(1, int(2.5 * S)), AA)
    if rng.random() < 0.4:  # skin-coloured distractor (a bread roll, a wooden ball, someone's elbow...)
        tone = SKIN_TONES[rng.integers(len(SKIN_TONES))]
        col = tuple(float(c * rng.uniform(0.9, 1.1)) for c in tone)
        cx = rng.uniform(0.04, 0.22) * W if rng.random() < 0.6 else rng.uniform(0.3, 0.8) * W
        cy = rng.uniform(0.05, 0.3) * H
        cv2.ellipse(img, (int(cx), int(cy)), (int(rng.uniform(12, 26) * S), int(rng.uniform(7, 15) * S)),
                    float(rng.uniform(0, 180)), 0, 360, col, -1, AA)
    return img


class Lighting:
    """Per-frame gain field (global drift + a moving gradient) and sensor noise from a small bank."""

    def __init__(self, rng: np.random.Generator, W: int, H: int, n_frames: int):
        self.n = max(1, n_frames - 1)
        self.X = (np.arange(W, dtype=np.float32) / W - 0.5)[None, :]
        self.Y = (np.arange(H, dtype=np.float32) / H - 0.5)[:, None]
        self.g = rng.uniform(0.85, 1.1), rng.uniform(0.85, 1.15)
        self.ax = rng.uniform(-0.35, 0.35, 2)
        self.ay = rng.uniform(-0.25, 0.25, 2)
        self.flick = rng.uniform(0.0, 0.03)
        sigma = rng.uniform(2.0, 6.0)
        self.noise = rng.normal(0, sigma, (4, H, W, 1)).astype(np.float32) + \
            rng.normal(0, sigma * 0.4, (4, H, W, 3)).astype(np.float32)
        self.rng = rng

    def apply(self, img: np.ndarray, i: int) -> np.ndarray:
        u = i / self.n
        s = 0.5 - 0.5 * np.cos(np.pi * u)
        g = self.g[0] + (self.g[1] - self.g[0]) * s + self.flick * np.sin(i * 1.7)
        ax = self.ax[0] + (self.ax[1] - self.ax[0]) * s
        ay = self.ay[0] + (self.ay[1] - self.ay[0]) * s
        G = (g * (1.0 + ax * self.X + ay * self.Y)).astype(np.float32)
        f = img.astype(np.float32)
        f *= G[..., None]
        f += self.noise[int(self.rng.integers(4))]
        np.clip(f, 0, 255, out=f)
        return f.astype(np.uint8)
