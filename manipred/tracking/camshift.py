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

Hand box (``hand_refine``, default on; ``hand_refine=False`` gives the tracker exactly as it was before, with
the box described in 3. above). The skin blob that CamShift follows is the hand *and* any bare forearm, so
its centroid box is too big and centred toward the wrist (mean IoU 0.29 without / 0.40 with a first-frame
hint on the synthetic quickstart set; see benchmarks/tracking_iou.md). With ``hand_refine``:

* Colour model: with ``ratio_hist`` the H×S histogram of the start window (as in 2.) is turned into
  P(target | colour) against the rest of the frame (valid pixels outside the window grown by half its size):
  ``fg / (fg + ratio_bg * bg * (n_fg / n_bg) ** ratio_prior + 1)`` on raw counts, so colours shared with a
  large background (a wooden table) fade; scaled so that the target's ``ratio_q`` quantile pixel maps to 255.
* Motion: with ``motion`` > 0 a running grey background (rate ``bg_alpha``, not updated inside the tracked
  window grown 1.5×, so a hand that stops stays foreground) gives a weight 1 - motion + motion ×
  min(|frame - background| / ``motion_thr``, 1), multiplied into the back-projection that CamShift sees:
  static skin-coloured distractors fade. Detection (start/re-detection) then takes the skin blob with the most
  motion-weighted area (the largest blob on the first frame).
* CamShift follows the blob with its own window (size smoothed as in 3., clamped to ``blob_max`` ×
  min(H, W), more when a large hint box needs it). The arm's entry point is the frame border nearest the
  start box. The output box comes from the back-projection pixels >= ``hand_thr`` in CamShift's window grown
  by a third: their major axis (moments), oriented away from the entry; when the blob is longer than 1.15 ×
  ``hand_len`` × its width (4 × the minor standard deviation), only the pixels within ``hand_len`` × width of
  the far end (the hand) are kept; the box is their 1st..99th percentile extent, its size clamped as in 3.
  and smoothed (weight ``hand_smoothing`` on the old size; the centre is not smoothed). When the colour
  touches the entry border beside the window (a bare arm running off the frame, where a skin-coloured object
  held at its end would look like the hand), CamShift's own window is the box instead.
* The lost test and re-detection work as in 4., on the un-weighted back-projection.

Speed (measured on the 2-core dev box): about 0.35 ms/frame at 320×240 and 0.6-0.7 ms/frame at 640×480
while tracking (the 640×480 frame is shrunk to 320×240 first; 1.2 ms with ``work_width=0``, full resolution);
a skin detection (start / re-detection) adds about 2 ms at the 320-px working size. ``hand_refine`` (motion
cue, hand box) roughly doubles the tracking cost: about 1.7 vs 0.9 ms/frame at 320×240 measured under load
in benchmarks/tracking_iou.md.

Hints: only the first frame's hint is used (later ones are ignored), so the tracker is the same whether or
not a dataset has box files beyond frame 0; use tracker ``boxes`` to follow the box files themselves.
"""
from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np

from manipred.registry import register
from manipred.tracking.base import Tracker


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes (x0, y0, x1, y1); ``a`` and ``b`` are (..., 4) and broadcast."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area = lambda x: np.clip(x[..., 2] - x[..., 0], 0, None) * np.clip(x[..., 3] - x[..., 1], 0, None)  # noqa: E731
    union = area(a) + area(b) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def skin_mask(frame_bgr: np.ndarray, h_max: int = 25, h_wrap: int = 175, s_min: int = 20,
              s_max: int = 170, r_min: int = 95) -> np.ndarray:
    """uint8 mask (255 = skin) from the RGB rule of Kovac et al. and an HSV hue/saturation band.
    ``r_min`` is Kovac's R > 95 (G and B bounds 40 and 20 scale with it; lower it for dark or dim skin)."""
    b, g, r = (c.astype(np.int16) for c in cv2.split(frame_bgr))
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    rgb = (r > r_min) & (g > r_min * 40 // 95) & (b > r_min * 20 // 95) & (mx - mn > 15) & (r - g > 15) & (r > b)
    hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
    h, s = hsv[..., 0], hsv[..., 1]
    band = ((h <= h_max) | (h >= h_wrap)) & (s >= s_min) & (s <= s_max)
    return (rgb & band).astype(np.uint8) * 255


@register("tracker", "camshift")
class CamShiftTracker(Tracker):
    """Mean-shift/CamShift hand tracker on a hue-saturation back-projection, skin-colour (re)initialised.

    Defaults: channels="hs", h_bins=16, s_bins=16, s_min=20, v_min=40, v_max=255 (back-projection mask),
    max_iter=10, eps=1.0 (CamShift termination), min_mass=0.3 (lost below 30% of the start density),
    size_smoothing=0.85, center_smoothing=0.0, min_size=0.05, max_size=0.4 (× min(H, W)), work_width=320,
    skin_h_max=25, skin_h_wrap=175, skin_s_min=20, skin_s_max=170, skin_r_min=95, skin_frac_for_hist=0.2,
    min_blob=0.002, hand_from_arm=True; hand_refine=True, hand_len=1.1, hand_thr=160, ratio_hist=True,
    ratio_bg=1.0, ratio_prior=0.0, ratio_q=0.5, motion=0.7, motion_thr=20, bg_alpha=0.05, hand_smoothing=0.5,
    blob_max=0.4. See the module docstring for what each does. ``lost`` and
    ``redetections`` report the state after the last ``step``.
    """

    name = "camshift"

    def __init__(self, channels: str = "hs", h_bins: int = 16, s_bins: int = 16, s_min: int = 20,
                 v_min: int = 40, v_max: int = 255, max_iter: int = 10, eps: float = 1.0,
                 min_mass: float = 0.3, size_smoothing: float = 0.85, center_smoothing: float = 0.0,
                 min_size: float = 0.05, max_size: float = 0.4, work_width: int = 320,
                 skin_h_max: int = 25, skin_h_wrap: int = 175, skin_s_min: int = 20, skin_s_max: int = 170,
                 skin_r_min: int = 95, skin_frac_for_hist: float = 0.2, min_blob: float = 0.002,
                 hand_from_arm: bool = True, hand_refine: bool = True, hand_len: float = 1.1,
                 hand_thr: int = 160, ratio_hist: bool = True, motion: float = 0.7, motion_thr: float = 20.0,
                 bg_alpha: float = 0.05, hand_smoothing: float = 0.5, ratio_bg: float = 1.0,
                 ratio_prior: float = 0.0, ratio_q: float = 0.5, blob_max: float = 0.4) -> None:
        if channels not in ("hs", "h"):
            raise ValueError(f"camshift channels must be 'hs' or 'h', got {channels!r}")
        if not (0.0 <= size_smoothing < 1.0 and 0.0 <= center_smoothing < 1.0):
            raise ValueError("camshift size_smoothing and center_smoothing must be in [0, 1)")
        if not (0.0 < min_size <= max_size <= 1.0):
            raise ValueError(f"camshift needs 0 < min_size <= max_size <= 1, got {min_size}, {max_size}")
        self.channels = channels
        self.h_bins, self.s_bins = int(h_bins), int(s_bins)
        self.s_min, self.v_min, self.v_max = int(s_min), int(v_min), int(v_max)
        self.max_iter, self.eps = int(max_iter), float(eps)
        self.min_mass = float(min_mass)
        self.size_smoothing, self.center_smoothing = float(size_smoothing), float(center_smoothing)
        self.min_size, self.max_size = float(min_size), float(max_size)
        self.work_width = int(work_width)
        self.skin_h_max, self.skin_h_wrap = int(skin_h_max), int(skin_h_wrap)
        self.skin_s_min, self.skin_s_max = int(skin_s_min), int(skin_s_max)
        self.skin_r_min = int(skin_r_min)
        self.skin_frac_for_hist = float(skin_frac_for_hist)
        self.min_blob = float(min_blob)
        self.hand_from_arm = bool(hand_from_arm)
        self.hand_refine = bool(hand_refine)
        self.hand_len, self.hand_thr = float(hand_len), int(hand_thr)
        self.ratio_hist = bool(ratio_hist)
        self.motion, self.motion_thr, self.bg_alpha = float(motion), float(motion_thr), float(bg_alpha)
        self.hand_smoothing = float(hand_smoothing)
        self.blob_max = float(blob_max)
        self.ratio_bg, self.ratio_prior, self.ratio_q = float(ratio_bg), float(ratio_prior), float(ratio_q)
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
        self._bg: np.ndarray | None = None  # running background (float32 grey, work coords), motion cue
        self._entry: np.ndarray | None = None  # where the arm enters the frame (work coords)
        self._hand_c: np.ndarray | None = None  # output hand box centre / size (work coords), hand_refine
        self._hand_s: np.ndarray | None = None
        self._hand_ratio: float | None = None  # hand length / blob width, calibrated from the hint
        self.redetections = 0  # how many times the skin detector re-placed the window since reset()

    def cache_key(self) -> dict[str, Any]:
        keys = ("channels", "h_bins", "s_bins", "s_min", "v_min", "v_max", "max_iter", "eps", "min_mass",
                "size_smoothing", "center_smoothing", "min_size", "max_size", "work_width", "skin_h_max",
                "skin_h_wrap", "skin_s_min", "skin_s_max", "skin_r_min", "skin_frac_for_hist", "min_blob",
                "hand_from_arm", "hand_refine", "hand_len", "hand_thr", "ratio_hist", "motion", "motion_thr",
                "bg_alpha", "hand_smoothing", "ratio_bg", "ratio_prior", "ratio_q", "blob_max")
        return {"name": self.name, **{k: getattr(self, k) for k in keys}}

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
            hand = self._hand_end(labels == i, x, y, w, h, W, H, area)
            if hand is not None:
                c, s = hand
                return c, np.clip(s, lo, hi)
        return np.array(cents[i], dtype=np.float64), np.clip(np.array([w, h], dtype=np.float64), lo, hi)

    @staticmethod
    def _hand_end(blob: np.ndarray, x: int, y: int, w: int, h: int, W: int, H: int,
                  area: int) -> tuple[np.ndarray, np.ndarray] | None:
        """For an elongated blob touching the frame border (an arm), a square at the end away from it."""
        long_horiz = w >= h
        length, width = (w, h) if long_horiz else (h, w)
        thick = area / max(length, 1)  # mean thickness of the blob across its long axis
        if length < 2.0 * max(thick, 1.0):
            return None
        touches = {"left": x <= 1, "right": x + w >= W - 1, "top": y <= 1, "bottom": y + h >= H - 1}
        if long_horiz:
            if touches["left"] == touches["right"]:
                return None
            side = min(2.0 * thick, length)
            x0 = (x + w - side) if touches["left"] else x
            sl = blob[y:y + h, int(x0):int(x0 + side)]
            if not sl.any():
                return None
            cy = y + float(np.mean(np.nonzero(sl)[0]))
            return np.array([x0 + side / 2.0, cy]), np.array([side, side])
        if touches["top"] == touches["bottom"]:
            return None
        side = min(2.0 * thick, length)
        y0 = (y + h - side) if touches["top"] else y
        sl = blob[int(y0):int(y0 + side), x:x + w]
        if not sl.any():
            return None
        cx = x + float(np.mean(np.nonzero(sl)[1]))
        return np.array([cx, y0 + side / 2.0]), np.array([side, side])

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
        H, W = frame.shape[:2]
        scale = min(1.0, self.work_width / float(W)) if self.work_width > 0 else 1.0
        small = frame if scale == 1.0 else cv2.resize(frame, (max(1, round(W * scale)), max(1, round(H * scale))),
                                                      interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        valid = cv2.inRange(hsv, (0, self.s_min, self.v_min), (180, 255, self.v_max))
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

    # ----------------------------------------------------------------------------------------- hand_refine
    def _motion_weight(self, small: np.ndarray) -> np.ndarray | None:
        """uint8 weight map (255 = moving, (1 - motion) * 255 = static) from a running background; None
        without a background yet (first frame) or with ``motion=0``. The background is updated afterwards,
        except inside the tracked window (so a hand that stops stays foreground)."""
        if self.motion <= 0:
            return None
        g = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        if self._bg is None or self._bg.shape != g.shape:
            self._bg = g.astype(np.float32)
            return None
        d = cv2.absdiff(g, cv2.convertScaleAbs(self._bg))
        fg = cv2.convertScaleAbs(d, alpha=255.0 / max(self.motion_thr, 1e-3))
        w = cv2.convertScaleAbs(fg, alpha=self.motion, beta=(1.0 - self.motion) * 255.0)
        upd = np.full(g.shape, 255, np.uint8)
        if self._center is not None:
            x, y, ww, hh = self._window(self._center, self._size * 1.5, g.shape)
            upd[y:y + hh, x:x + ww] = 0
        cv2.accumulateWeighted(g, self._bg, self.bg_alpha, upd)
        return w

    def _detect_blob(self, small: np.ndarray, skin: np.ndarray,
                     weight: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The skin blob (hand and any bare forearm) with the most (motion-weighted) area -> (centre, size)."""
        skin = cv2.morphologyEx(skin, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, labels, stats, cents = cv2.connectedComponentsWithStats(skin, connectivity=8)
        if n <= 1:
            return None
        area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        H, W = small.shape[:2]
        ok = area >= self.min_blob * H * W
        if not ok.any():
            return None
        score = area if weight is None else np.bincount(labels.ravel(), weights=weight.ravel(), minlength=n)[1:]
        i = 1 + int(np.argmax(np.where(ok, score, -1.0)))
        if self.hand_from_arm:
            hand = self._hand_end(labels == i, *(int(v) for v in stats[i, :4]), W, H, int(stats[i, 4]))
            if hand is not None:
                return hand
        x, y, w, h = (float(v) for v in stats[i, :4])
        return np.array([x + w / 2.0, y + h / 2.0]), np.array([max(w, 2.0), max(h, 2.0)])

    def _set_entry(self, center: np.ndarray, size: np.ndarray, shape) -> None:
        """The arm enters from the frame border nearest to the starting box."""
        H, W = shape[:2]
        x0, y0 = center - size / 2
        x1, y1 = center + size / 2
        d = [x0, W - x1, y0, H - y1]
        k = int(np.argmin(d))
        self._entry = np.array([[0.0, center[1]], [W, center[1]], [center[0], 0.0], [center[0], H]][k])

    def _extract_hand(self, bp: np.ndarray, win: tuple[int, int, int, int],
                      bp0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """Hand box inside the blob around ``win``: the part of the blob's major axis farthest from the arm's
        entry, ``hand_len`` × the blob's width long (the whole blob when it is not that elongated)."""
        H, W = bp.shape[:2]
        x, y, w, h = win
        mx, my = w // 3 + 1, h // 3 + 1
        xa, ya, xb, yb = max(0, x - mx), max(0, y - my), min(W, x + w + mx), min(H, y + h + my)
        roi = bp[ya:yb, xa:xb]
        mask = cv2.threshold(roi, self.hand_thr - 1, 1, cv2.THRESH_BINARY)[1]
        m = cv2.moments(mask, True)
        if m["m00"] < 8:
            return None
        c = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        a, b, d = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
        root = np.sqrt(((a - d) / 2) ** 2 + b * b)
        minor = (a + d) / 2 - root  # eigenvalues of the covariance; the major axis is at angle theta
        theta = 0.5 * np.arctan2(2 * b, a - d)
        u = np.array([np.cos(theta), np.sin(theta)])
        width = 4.0 * np.sqrt(max(minor, 0.25))
        cf = c + (xa, ya)
        if self._entry is not None and float(np.dot(u, cf - self._entry)) < 0:
            u = -u
        ys, xs = np.nonzero(mask)
        sp = (xs - c[0]) * u[0] + (ys - c[1]) * u[1]
        n = len(sp)
        k = n // 100
        lo_s, hi_s = np.partition(sp, (k, n - 1 - k))[[k, n - 1 - k]]
        ratio = self._hand_ratio if self._hand_ratio is not None else self.hand_len
        ell = ratio * width
        if hi_s - lo_s > 1.15 * ell:
            if self._entry is not None and self._arm_off_frame(bp if bp0 is None else bp0, (xa, ya, xb, yb)):
                # a bare arm running off the frame: where the hand is along it is unknown (a skin-coloured
                # object held at its end looks the same), so keep CamShift's own box there
                return np.array([x + w / 2.0, y + h / 2.0]), np.array([w, h], dtype=np.float64)
            keep = sp >= hi_s - ell
            xs, ys = xs[keep], ys[keep]
            n = len(xs)
            k = n // 100
        bx0, bx1 = np.partition(xs, (k, n - 1 - k))[[k, n - 1 - k]]
        by0, by1 = np.partition(ys, (k, n - 1 - k))[[k, n - 1 - k]]
        bx0, bx1, by0, by1 = bx0 + xa, bx1 + xa + 1.0, by0 + ya, by1 + ya + 1.0
        return np.array([(bx0 + bx1) / 2, (by0 + by1) / 2]), np.array([max(bx1 - bx0, 2.0), max(by1 - by0, 2.0)])

    def _arm_off_frame(self, bp: np.ndarray, roi: tuple[int, int, int, int]) -> bool:
        """Whether the tracked colour touches the entry border alongside ``roi`` (xa, ya, xb, yb): a bare arm
        that runs on off the frame (rather than ending at a sleeve)."""
        H, W = bp.shape[:2]
        ex, ey = self._entry
        xa, ya, xb, yb = roi
        if ex <= 0:
            strip = bp[ya:yb, :2]
        elif ex >= W:
            strip = bp[ya:yb, W - 2:]
        elif ey <= 0:
            strip = bp[:2, xa:xb]
        else:
            strip = bp[H - 2:, xa:xb]
        n = cv2.countNonZero(cv2.threshold(strip, self.hand_thr - 1, 255, cv2.THRESH_BINARY)[1]) if strip.size else 0
        return n >= 4

    def _hand_out(self, hand, scale: float, full_shape, fresh: bool = False) -> np.ndarray:
        if hand is not None:
            c, s = hand
            s = np.clip(s, *self._size_bounds(self._small_shape))
            if fresh or self._hand_c is None:
                self._hand_c, self._hand_s = c, s
            else:
                a = self.hand_smoothing
                self._hand_c = c
                self._hand_s = a * self._hand_s + (1 - a) * s
        if self._hand_c is None:
            self._hand_c, self._hand_s = self._center, self._size
        c, s = self._hand_c, self._hand_s
        box = np.array([c[0] - s[0] / 2, c[1] - s[1] / 2, c[0] + s[0] / 2, c[1] + s[1] / 2]) / scale
        H, W = full_shape[:2]
        return np.clip(box, [0, 0, 0, 0], [W, H, W, H]).astype(np.float64)

    def _step_hand(self, frame: np.ndarray, hint: np.ndarray | None) -> np.ndarray:
        H, W = frame.shape[:2]
        scale = min(1.0, self.work_width / float(W)) if self.work_width > 0 else 1.0
        small = frame if scale == 1.0 else cv2.resize(frame, (max(1, round(W * scale)), max(1, round(H * scale))),
                                                      interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        valid = cv2.inRange(hsv, (0, self.s_min, self.v_min), (180, 255, self.v_max))
        Hs, Ws = small.shape[:2]
        self._small_shape = small.shape
        blob_hi = self.blob_max * min(Hs, Ws)  # the blob window's largest side (more for a large hint box)
        if self._hint_size is not None:
            blob_hi = max(blob_hi, 1.5 * self._size_bounds(small.shape)[1])
        weight = self._motion_weight(small)
        first = self._t == 0
        self._t += 1

        if self._hist is None:
            skin = None
            hint_box = None
            if first and hint is not None:
                hb = np.asarray(hint, dtype=np.float64).reshape(-1)[:4] * scale
                center = np.array([(hb[0] + hb[2]) / 2, (hb[1] + hb[3]) / 2])
                size = np.array([max(hb[2] - hb[0], 2.0), max(hb[3] - hb[1], 2.0)])
                self._hint_size = size.copy()
                hint_box = (center, size)
            else:
                skin = self._skin(small)
                found = self._detect_blob(small, skin, weight)
                if found is None:
                    self.lost = True
                    lo, hi = self._size_bounds(small.shape)
                    self._place(np.array([Ws / 2, Hs / 2]), np.array([hi, hi]))
                    return self._hand_out(None, scale, frame.shape)
                center, size = found
            self._learn(hsv, valid, small, center, size, skin)
            self._set_entry(center, size, small.shape)
            self._place(center, size)
            self.lost = False
            if hint_box is not None:
                return self._hand_out(hint_box, scale, frame.shape, fresh=True)
            bp = self._backproject(hsv, valid)
            return self._hand_out(self._extract_hand(bp, self._window(center, size, small.shape)), scale,
                                  frame.shape, fresh=True)

        bp0 = self._backproject(hsv, valid)
        bp = bp0 if weight is None else cv2.multiply(bp0, weight, scale=1.0 / 255.0)
        win = self._window(self._center, self._size, small.shape)
        rot, new = cv2.CamShift(bp, win, self._criteria)
        (cx, cy), _, _ = rot
        nx, ny, nw, nh = new
        lost = (nw < 2 or nh < 2 or not (0 <= cx < Ws and 0 <= cy < Hs)
                or self._density(bp0, (nx, ny, nw, nh)) < self.min_mass * self._ref_density)
        if lost:
            skin = self._skin(small) if self._from_skin else cv2.threshold(bp0, 127, 255, cv2.THRESH_BINARY)[1]
            found = self._detect_blob(small, skin, weight)
            if found is not None and (self._density(bp0, self._window(*found, small.shape))
                                      < self.min_mass * self._ref_density):
                found = None
            if found is None:
                self.lost = True
                return self._hand_out(None, scale, frame.shape)
            self.redetections += 1
            self._place(*found)
            self.lost = False
            return self._hand_out(self._extract_hand(bp, self._window(*found, small.shape), bp0), scale, frame.shape,
                                  fresh=True)
        self.lost = False
        k = self._since_place + 1
        a = min(self.size_smoothing, k / (k + 1.0))
        size = np.clip(a * self._size + (1 - a) * np.array([nw, nh], dtype=np.float64), 2.0, blob_hi)
        self._place(np.array([cx, cy]), size, fresh=False)
        return self._hand_out(self._extract_hand(bp, (nx, ny, nw, nh), bp0), scale, frame.shape)


def evaluate_iou(tracker: Tracker, frames: Sequence[np.ndarray] | np.ndarray, gt_boxes: np.ndarray,
                 hints: str = "none") -> tuple[float, np.ndarray]:
    """Run ``tracker`` over ``frames`` (after ``reset()``) and compare its boxes with ``gt_boxes`` (T×4,
    x0, y0, x1, y1). ``hints``: ``"none"`` (no hint: the tracker starts itself, e.g. from skin colour),
    ``"first"`` (the ground-truth box of frame 0 only), or ``"all"`` (every frame's, as the dataset gives
    them). Returns (mean IoU, per-frame IoU array)."""
    if hints not in ("none", "first", "all"):
        raise ValueError(f"hints must be 'none', 'first' or 'all', got {hints!r}")
    gt = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    if len(frames) != len(gt):
        raise ValueError(f"{len(frames)} frames but {len(gt)} ground-truth boxes")
    tracker.reset()
    out = np.empty_like(gt)
    for t, frame in enumerate(frames):
        hint = gt[t] if hints == "all" or (hints == "first" and t == 0) else None
        out[t] = tracker.step(frame, hint)
    per = box_iou(out, gt)
    return float(per.mean()) if len(per) else 0.0, per
