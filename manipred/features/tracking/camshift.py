"""The ``camshift`` tracker: mean-shift/CamShift on a hue–saturation back-projection, as in the paper
(Bradski 1998; Comaniciu et al. 2000), with a skin-colour detector to start and to recover.

Per frame (causal: frame t uses frames <= t only):

1. The frame is shrunk to at most ``work_width`` px wide (default 320; boxes are mapped back to full
   resolution) and converted to HSV. Pixels with S < ``s_min`` or V outside [``v_min``, ``v_max``] have
   unreliable hue and are masked out of the back-projection.
2. Start. On the first frame after ``reset()``, a ``hint`` box (the dataset's box) initialises the window;
   without one the skin detector does. The colour model is the H×S histogram (``h_bins``×``s_bins``; or
   hue only with ``channels="h"``) of the window's valid pixels -- only its skin pixels when at least
   ``skin_frac_for_hist`` of them are skin. The histogram stays fixed afterwards.
3. Track. ``cv2.CamShift`` on the back-projection, terminated after ``max_iter`` iterations or a shift below
   ``eps`` px. The output centre is CamShift's centroid; the output size is an exponential moving average
   (weight ``size_smoothing`` on the old size) of CamShift's window size, clamped to
   [``min_size``, ``max_size``] × min(frame H, W) (widened to 0.8..1.25 × the start hint's size when
   that falls outside) -- CamShift sizes jitter a lot from frame to frame.
   Right after a (re)start the weight is k/(k+1) at the k-th tracked frame (a running mean) until it
   reaches ``size_smoothing``, so a wrong initial size is corrected within a few frames. When started
   from a hint, CamShift's sizes are scaled by (hint size / CamShift's size on the start frame), so that
   a colour blob larger than the box (a hand with bare forearm) still gives boxes the size of the hint.
   ``center_smoothing`` (default 0: none) does the same for the centre. The next search window is the
   smoothed box, not CamShift's raw one, which keeps it from collapsing or exploding.
4. Lost. The target counts as lost when CamShift's window collapses (a side < 2 work px), its centroid
   leaves the frame, or the mean back-projection in the window falls below ``min_mass`` × its value at the
   start. Then the skin detector runs on the frame (again every frame until it finds something; the last
   box is held meanwhile) and the window jumps to what it finds, provided the tracked colour model agrees
   (mean back-projection there >= ``min_mass`` × the start value). If the colour model was not learnt from
   skin (a hint box on a non-skin target), the largest blob of back-projection > 50% is used instead.

Skin detector: a pixel is skin when it passes the RGB rule of Kovac et al. (2003) (R>95, G>40, B>20,
max-min>15, |R-G|>15, R>G, R>B; 95 is ``skin_r_min``) and its HSV hue is red-orange (H <= ``skin_h_max``
or H >= ``skin_h_wrap``, OpenCV's 0..180 scale) with ``skin_s_min`` <= S <= ``skin_s_max`` (the upper
bound rejects strongly saturated orange/yellow objects). The mask is opened with a 3×3 kernel and its
largest connected blob (at least ``min_blob`` of the frame area) is taken. With ``hand_from_arm`` (default
on) an elongated blob that touches the frame border (an arm coming into view) is reduced to a square at its
far end, the hand.

Hand box (``hand_refine``, default on): a second algorithm on the same colour model, in
:mod:`manipred.features.tracking.hand_refine`, gives a box on the hand rather than on the hand and forearm;
``hand_refine=False`` gives the tracker exactly as described above.

Settings: every argument is a field of :class:`CamShiftSettings` (defined once: the tracker's arguments,
attributes and cache key).

Speed: a 640×480 frame is shrunk to the 320-px working width first (``work_width=0``: full resolution, about
twice the cost); a skin detection (start / re-detection) costs more than a tracking step, and ``hand_refine``
(motion cue, hand box) roughly doubles the tracking cost (benchmarks/tracking_iou.md,
benchmarks/one_off_timings.md).

Hints: only the first frame's hint is used (later ones are ignored), so the tracker is the same whether or
not a dataset has box files beyond frame 0; use tracker ``boxes`` to follow the box files themselves.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import cv2
import numpy as np

from manipred.core.registry import register
from manipred.features.tracking.base import Tracker
from manipred.features.tracking.hand_refine import HandRefine, downscaled_hsv
from manipred.features.tracking.skin import hand_end, skin_mask

_TYPES = {"int": int, "float": float, "bool": bool, "str": str}


@dataclass
class CamShiftSettings:
    """Every setting of the ``camshift`` tracker, defined once: they are the tracker's arguments (with these
    defaults), its attributes and its cache key. What each does: the module docstrings of
    :mod:`manipred.features.tracking.camshift` and :mod:`manipred.features.tracking.hand_refine`."""

    channels: str = "hs"            # "hs": hue × saturation histogram; "h": hue only
    h_bins: int = 16                # histogram bins
    s_bins: int = 16
    s_min: int = 20                 # back-projection mask: S >= s_min, v_min <= V <= v_max
    v_min: int = 40
    v_max: int = 255
    max_iter: int = 10              # CamShift termination
    eps: float = 1.0
    min_mass: float = 0.3           # lost below this fraction of the start window's density
    size_smoothing: float = 0.85    # EMA weight on the old size / centre
    center_smoothing: float = 0.0
    min_size: float = 0.05          # box side bounds, × min(H, W)
    max_size: float = 0.4
    work_width: int = 320           # frames are shrunk to at most this width (0: full resolution)
    skin_h_max: int = 25            # skin rule: hue band, saturation band, Kovac's R threshold
    skin_h_wrap: int = 175
    skin_s_min: int = 20
    skin_s_max: int = 170
    skin_r_min: int = 95
    skin_frac_for_hist: float = 0.2  # learn the colour model from skin pixels when at least this share
    min_blob: float = 0.002         # smallest skin blob, × frame area
    hand_from_arm: bool = True      # an arm blob touching the border -> the square at its far end
    hand_refine: bool = True        # the hand-box algorithm (manipred.features.tracking.hand_refine)
    hand_len: float = 1.1           # hand_refine: hand length / blob width
    hand_thr: int = 160             # hand_refine: back-projection threshold of the hand pixels
    ratio_hist: bool = True         # hand_refine: P(target | colour) against the rest of the frame
    motion: float = 0.7             # hand_refine: weight of the motion cue (0: off)
    motion_thr: float = 20.0        # hand_refine: grey difference counted as full motion
    bg_alpha: float = 0.05          # hand_refine: running background rate
    hand_smoothing: float = 0.5     # hand_refine: EMA weight on the old hand box size
    ratio_bg: float = 1.0           # hand_refine: ratio histogram's background weight, prior, quantile
    ratio_prior: float = 0.0
    ratio_q: float = 0.5
    blob_max: float = 0.4           # hand_refine: CamShift window's largest side, × min(H, W)

    def __post_init__(self) -> None:
        for f in fields(CamShiftSettings):  # YAML/CLI values arrive as int for float etc.: normalise them
            setattr(self, f.name, _TYPES[f.type](getattr(self, f.name)))
        if self.channels not in ("hs", "h"):
            raise ValueError(f"camshift channels must be 'hs' or 'h', got {self.channels!r}")
        if not (0.0 <= self.size_smoothing < 1.0 and 0.0 <= self.center_smoothing < 1.0):
            raise ValueError("camshift size_smoothing and center_smoothing must be in [0, 1)")
        if not (0.0 < self.min_size <= self.max_size <= 1.0):
            raise ValueError(f"camshift needs 0 < min_size <= max_size <= 1, got {self.min_size}, {self.max_size}")


@register("tracker", "camshift")
@dataclass(eq=False, repr=False)
class CamShiftTracker(CamShiftSettings, HandRefine, Tracker):
    """Mean-shift/CamShift hand tracker on a hue-saturation back-projection, skin-colour (re)initialised.

    Its arguments are the fields of :class:`CamShiftSettings`. ``hand_refine`` (default) runs the hand-box
    algorithm of :class:`~manipred.features.tracking.hand_refine.HandRefine`, else the paper's CamShift box. ``lost``
    and ``redetections`` report the state after the last ``step``.
    """

    name = "camshift"

    def __post_init__(self) -> None:
        super().__post_init__()
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, self.max_iter, self.eps)
        self.reset()

    # ----------------------------------------------------------------------------------------- state
    def reset(self) -> None:
        self._hist: np.ndarray | None = None
        self._ref_density = 0.0
        self._from_skin = True  # whether the colour model was learnt from skin pixels
        self._center: np.ndarray | None = None  # work coords
        self._size: np.ndarray | None = None  # (w, h), work coords
        self._t = 0
        self._hint_size: np.ndarray | None = None  # (w, h) of the start hint, work coords
        self._size_ratio = np.ones(2)  # hint size / CamShift's size on the start frame (1 without a hint)
        self._since_place = 0  # tracked frames since the window was last (re)placed by a hint or detection
        self.lost = False  # whether the last step found no target (the box was held)
        self.redetections = 0  # how many times the skin detector re-placed the window since reset()
        self._reset_hand()

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, **asdict(self.settings())}

    def settings(self) -> CamShiftSettings:
        """This tracker's settings alone (no tracking state)."""
        return CamShiftSettings(**{f.name: getattr(self, f.name) for f in fields(CamShiftSettings)})

    # ----------------------------------------------------------------------------------------- helpers
    def _skin(self, small: np.ndarray) -> np.ndarray:
        return skin_mask(small, self.skin_h_max, self.skin_h_wrap, self.skin_s_min, self.skin_s_max,
                         self.skin_r_min)

    def _size_bounds(self, shape) -> tuple[float, float]:
        m = float(min(shape[:2]))
        lo, hi = max(2.0, self.min_size * m), max(2.0, self.max_size * m)
        if self._hint_size is not None:  # started from a hint box: its size is always allowed
            lo, hi = min(lo, 0.8 * float(self._hint_size.min())), max(hi, 1.25 * float(self._hint_size.max()))
        return max(2.0, lo), hi

    def _detect(self, small: np.ndarray, skin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """Largest blob of ``skin`` (default: the skin mask of ``small``) -> (centre, size) in work coords."""
        if skin is None:
            skin = self._skin(small)
        skin = cv2.morphologyEx(skin, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, labels, stats, cents = cv2.connectedComponentsWithStats(skin, connectivity=8)
        if n <= 1:
            return None
        i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = stats[i, cv2.CC_STAT_AREA]
        H, W = small.shape[:2]
        if area < self.min_blob * H * W:
            return None
        x, y, w, h = (int(v) for v in stats[i, :4])
        lo, hi = self._size_bounds(small.shape)
        if self.hand_from_arm:
            hand = hand_end(labels == i, x, y, w, h, W, H, area)
            if hand is not None:
                c, s = hand
                return c, np.clip(s, lo, hi)
        return np.array(cents[i], dtype=np.float64), np.clip(np.array([w, h], dtype=np.float64), lo, hi)

    def _backproject(self, hsv: np.ndarray, valid: np.ndarray) -> np.ndarray:
        if self.channels == "hs":
            bp = cv2.calcBackProject([hsv], [0, 1], self._hist, [0, 180, 0, 256], 1)
        else:
            bp = cv2.calcBackProject([hsv], [0], self._hist, [0, 180], 1)
        return cv2.bitwise_and(bp, valid)

    @staticmethod
    def _window(center: np.ndarray, size: np.ndarray, shape) -> tuple[int, int, int, int]:
        H, W = shape[:2]
        w = int(min(max(round(size[0]), 2), W))
        h = int(min(max(round(size[1]), 2), H))
        x = int(min(max(round(center[0] - w / 2.0), 0), W - w))
        y = int(min(max(round(center[1] - h / 2.0), 0), H - h))
        return x, y, w, h

    @staticmethod
    def _density(bp: np.ndarray, win: tuple[int, int, int, int]) -> float:
        x, y, w, h = win
        roi = bp[y:y + h, x:x + w]
        return float(roi.mean()) / 255.0 if roi.size else 0.0

    def _learn(self, hsv: np.ndarray, valid: np.ndarray, small: np.ndarray, center: np.ndarray,
               size: np.ndarray, skin: np.ndarray | None) -> None:
        x, y, w, h = self._window(center, size, hsv.shape)
        mask = np.zeros(valid.shape, np.uint8)
        mask[y:y + h, x:x + w] = valid[y:y + h, x:x + w]
        if skin is None:
            skin = self._skin(small)
        skin_in = cv2.bitwise_and(mask, skin)
        n_valid = cv2.countNonZero(mask)
        self._from_skin = bool(n_valid and cv2.countNonZero(skin_in) >= self.skin_frac_for_hist * n_valid)
        if self._from_skin:
            mask = skin_in
        if cv2.countNonZero(mask) == 0:  # nothing with reliable colour: use the whole window
            mask[y:y + h, x:x + w] = 255
        hist = self._calc_hist(hsv, mask)
        if self.ratio_hist and self.hand_refine:  # P(target | colour): fg vs the rest of the frame
            outside = valid.copy()
            m = max(w, h) // 2
            outside[max(0, y - m):y + h + m, max(0, x - m):x + w + m] = 0
            bg = self._calc_hist(hsv, outside)
            nf, nb = float(hist.sum()), float(bg.sum())
            if nf > 0 and nb > 0:
                fg = hist
                r = fg / (fg + self.ratio_bg * bg * (nf / nb) ** self.ratio_prior + 1.0)
                # scale so that the target's median pixel maps to 255 (not its rarest, least shared colour)
                order = np.argsort(r, axis=None)
                cum = np.cumsum(fg.ravel()[order])
                rq = float(r.ravel()[order][min(np.searchsorted(cum, self.ratio_q * cum[-1]), len(order) - 1)])
                hist = (np.minimum(r / max(rq, 1e-6), 1.0) * 255.0).astype(np.float32)
        else:
            cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
        self._hist = hist
        bp = self._backproject(hsv, valid)
        self._ref_density = max(self._density(bp, (x, y, w, h)), 1e-3)

    def _calc_hist(self, hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if self.channels == "hs":
            return cv2.calcHist([hsv], [0, 1], mask, [self.h_bins, self.s_bins], [0, 180, 0, 256])
        return cv2.calcHist([hsv], [0], mask, [self.h_bins], [0, 180])

    def _place(self, center: np.ndarray, size: np.ndarray, fresh: bool = True) -> None:
        self._center = np.asarray(center, dtype=np.float64)
        self._size = np.asarray(size, dtype=np.float64)
        self._since_place = 0 if fresh else self._since_place + 1

    def _output(self, scale: float, full_shape) -> np.ndarray:
        c, s = self._center, self._size
        box = np.array([c[0] - s[0] / 2, c[1] - s[1] / 2, c[0] + s[0] / 2, c[1] + s[1] / 2]) / scale
        H, W = full_shape[:2]
        return np.clip(box, [0, 0, 0, 0], [W, H, W, H]).astype(np.float64)

    # ----------------------------------------------------------------------------------------- step
    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        if hint is not None and not np.isfinite(np.asarray(hint, dtype=np.float64)).all():
            hint = None  # a box-file row with no hand: start from the skin detector instead
        if self.hand_refine:
            return self._step_hand(frame, hint)
        scale, small, hsv, valid = downscaled_hsv(frame, self.work_width, self.s_min, self.v_min, self.v_max)
        lo, hi = self._size_bounds(small.shape)
        first = self._t == 0
        self._t += 1

        if self._hist is None:
            skin = None
            if first and hint is not None:
                hb = np.asarray(hint, dtype=np.float64).reshape(-1)[:4] * scale
                center = np.array([(hb[0] + hb[2]) / 2, (hb[1] + hb[3]) / 2])
                size = np.array([max(hb[2] - hb[0], 2.0), max(hb[3] - hb[1], 2.0)])
                self._hint_size = size.copy()
            else:
                skin = self._skin(small)
                found = self._detect(small, skin)
                if found is None:  # nothing yet: a centred box of the largest size, retry next frame
                    self.lost = True
                    self._place(np.array([small.shape[1] / 2, small.shape[0] / 2]), np.array([hi, hi]))
                    return self._output(scale, frame.shape)
                center, size = found
            self._learn(hsv, valid, small, center, size, skin)
            self._place(center, size)
            if self._hint_size is not None:  # calibrate: CamShift's own size for this target vs the hint's
                bp = self._backproject(hsv, valid)
                _, (_, _, cw, ch) = cv2.CamShift(bp, self._window(center, size, small.shape), self._criteria)
                if cw >= 2 and ch >= 2:
                    self._size_ratio = np.clip(size / np.array([cw, ch], dtype=np.float64), 0.25, 4.0)
            self.lost = False
            return self._output(scale, frame.shape)

        bp = self._backproject(hsv, valid)
        win = self._window(self._center, self._size, small.shape)
        rot, new = cv2.CamShift(bp, win, self._criteria)
        (cx, cy), _, _ = rot
        nx, ny, nw, nh = new
        Hs, Ws = small.shape[:2]
        lost = (nw < 2 or nh < 2 or not (0 <= cx < Ws and 0 <= cy < Hs)
                or self._density(bp, (nx, ny, nw, nh)) < self.min_mass * self._ref_density)
        if lost:
            if self._from_skin:
                found = self._detect(small)
            else:  # a non-skin target (hint-initialised): its own colour model's strong responses
                found = self._detect(small, cv2.threshold(bp, 127, 255, cv2.THRESH_BINARY)[1])
            if found is not None and (self._density(bp, self._window(*found, small.shape))
                                      < self.min_mass * self._ref_density):
                found = None  # skin, but not the colours of the target we were following
            if found is None:
                self.lost = True
                return self._output(scale, frame.shape)
            self.redetections += 1
            self._place(*found)
            self.lost = False
            return self._output(scale, frame.shape)
        self.lost = False
        k = self._since_place + 1  # warm-up: a running mean over the frames since the (re)start
        a, b = min(self.size_smoothing, k / (k + 1.0)), min(self.center_smoothing, k / (k + 1.0))
        raw = np.array([nw, nh], dtype=np.float64) * self._size_ratio
        size = np.clip(a * self._size + (1 - a) * raw, lo, hi)
        center = b * self._center + (1 - b) * np.array([cx, cy])
        self._place(center, size, fresh=False)
        return self._output(scale, frame.shape)
