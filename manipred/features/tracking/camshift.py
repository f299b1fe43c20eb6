"""The ``camshift`` tracker: CamShift on a colour back-projection, as in the paper (Bradski 1998), started and
recovered by a skin-colour detector (:mod:`.skin`). The histogram is hue × saturation × value: hue and saturation
alone do not tell a hand from a wooden table of its hue, its brightness does. Causal; only the first frame's hint
is used.

The colour model is learnt once, on the start window (the hint box, else the largest skin blob). CamShift's
window size jitters, so the box size is an EMA (a running mean right after a (re)start, so a wrong start size is
soon corrected), clamped, and after a hint scaled by hint size / CamShift's size on the start frame (a bare
forearm still gives boxes of the hint's size); the smoothed box is the next search window, so it neither
collapses nor explodes. The target is lost when the window collapses, leaves the frame or its density falls below
``min_mass`` × the start value; the window then jumps to a skin blob the colour model agrees with.
``hand_refine`` (default) gives a box on the hand, not the forearm (:mod:`.hand_refine`).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np

from manipred.core.registry import register
from manipred.features.tracking.base import Tracker
from manipred.features.tracking.hand_refine import HandRefine
from manipred.features.tracking.skin import hand_end, skin_mask

_TYPES = {"int": int, "float": float, "bool": bool, "str": str}


def downscaled_hsv(frame: np.ndarray, work_width: int, s_min: int, v_min: int, v_max: int):
    """(scale, the frame shrunk to ``work_width`` (never enlarged), its HSV, the mask of pixels bright and
    saturated enough to hold hue)."""
    H, W = frame.shape[:2]
    scale = min(1.0, work_width / float(W)) if work_width > 0 else 1.0
    small = frame if scale == 1.0 else cv2.resize(frame, (max(1, round(W * scale)), max(1, round(H * scale))),
                                                  interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    return scale, small, hsv, cv2.inRange(hsv, (0, s_min, v_min), (180, 255, v_max))


@register("tracker", "camshift")
@dataclass(eq=False, repr=False)
class CamShiftTracker(HandRefine, Tracker):
    """Mean-shift/CamShift hand tracker on a hue-saturation-value back-projection, skin-colour (re)initialised.

    Its fields are its arguments, attributes and cache key; ``lost`` and ``redetections`` report the last step.
    """

    name = "camshift"
    channels: str = "hs"            # "hs": hue × saturation histogram; "h": hue only
    h_bins: int = 16                # histogram bins
    s_bins: int = 16
    v_bins: int = 12                # value (brightness) bins: a hand and a table of one hue differ in brightness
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
        for f in fields(self):  # YAML/CLI values arrive as int for float etc.: normalise them
            setattr(self, f.name, _TYPES[f.type](getattr(self, f.name)))
        if min(self.h_bins, self.s_bins, self.v_bins) < 1 or self.s_bins * self.v_bins > 256:
            raise ValueError("camshift needs h_bins, s_bins, v_bins >= 1 and s_bins × v_bins <= 256 (v_bins 1: no "
                             f"value channel), got {self.h_bins}, {self.s_bins}, {self.v_bins}")
        if self.channels not in ("hs", "h"):
            raise ValueError(f"camshift channels must be 'hs' or 'h', got {self.channels!r}")
        if not (0.0 <= self.size_smoothing < 1.0 and 0.0 <= self.center_smoothing < 1.0):
            raise ValueError("camshift size_smoothing and center_smoothing must be in [0, 1)")
        if not (0.0 < self.min_size <= self.max_size <= 1.0):
            raise ValueError(f"camshift needs 0 < min_size <= max_size <= 1, got {self.min_size}, {self.max_size}")
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, self.max_iter, self.eps)
        v = np.arange(256)
        s_bin = v * self.s_bins // 256 * self.v_bins if self.channels == "hs" else 0 * v
        self._sv_luts = (s_bin.astype(np.uint8), (v * self.v_bins // 256).astype(np.uint8))
        self.reset()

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
        self.lost = False
        self.redetections = 0
        self._reset_hand()

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, **{f.name: getattr(self, f.name) for f in fields(self)}}

    def _skin(self, small: np.ndarray) -> np.ndarray:
        return skin_mask(small, self.skin_h_max, self.skin_h_wrap, self.skin_s_min, self.skin_s_max,
                         self.skin_r_min)

    def _size_bounds(self, shape) -> tuple[float, float]:
        m = float(min(shape[:2]))
        lo, hi = max(2.0, self.min_size * m), max(2.0, self.max_size * m)
        if self._hint_size is not None:  # started from a hint box: its size is always allowed
            lo, hi = min(lo, 0.8 * float(self._hint_size.min())), max(hi, 1.25 * float(self._hint_size.max()))
        return max(2.0, lo), hi

    def _detect(self, small: np.ndarray, skin: np.ndarray, weight: np.ndarray | None = None):
        """The opened ``skin`` mask's blob with the most (``weight``-ed) area, at least ``min_blob`` of the frame,
        as (centre, size) in work coords, or None: its hand end for an arm (``hand_from_arm``), else for
        ``hand_refine`` its box (hand and forearm), else its centroid and size within the size bounds."""
        skin = cv2.morphologyEx(skin, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, labels, stats, cents = cv2.connectedComponentsWithStats(skin, connectivity=8)
        area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        H, W = skin.shape[:2]
        ok = area >= self.min_blob * H * W
        if not ok.any():
            return None
        score = area if weight is None else np.bincount(labels.ravel(), weights=weight.ravel(), minlength=n)[1:]
        i = 1 + int(np.argmax(np.where(ok, score, -1.0)))
        x, y, w, h, a = (int(v) for v in stats[i, :5])
        hand = hand_end(labels == i, x, y, w, h, W, H, a) if self.hand_from_arm else None
        if self.hand_refine:
            return hand or (np.array([x + w / 2.0, y + h / 2.0]), np.array([max(w, 2.0), max(h, 2.0)]))
        lo, hi = self._size_bounds(small.shape)
        if hand is not None:
            return hand[0], np.clip(hand[1], lo, hi)
        return np.array(cents[i], dtype=np.float64), np.clip(np.array([w, h], dtype=np.float64), lo, hi)

    def _redetect(self, small: np.ndarray, bp: np.ndarray, weight: np.ndarray | None):
        """After a loss: a blob of skin (of strong back-projection for a colour model not learnt from skin) that
        the colour model agrees with, where the window jumps; or None."""
        mask = self._skin(small) if self._from_skin else cv2.threshold(bp, 127, 255, cv2.THRESH_BINARY)[1]
        found = self._detect(small, mask, weight)
        if found is None or self._density(bp, self._window(*found, small.shape)) < self.min_mass * self._ref_density:
            return None
        self.redetections += 1
        self._place(*found)
        return found

    def _start_from_hint(self, hint: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        hb = np.asarray(hint, dtype=np.float64).reshape(-1)[:4] * scale
        self._hint_size = np.array([max(hb[2] - hb[0], 2.0), max(hb[3] - hb[1], 2.0)])
        return np.array([(hb[0] + hb[2]) / 2, (hb[1] + hb[3]) / 2]), self._hint_size.copy()

    def _planes(self, hsv: np.ndarray) -> list[np.ndarray]:
        """[hsv, one channel of (saturation bin) × v_bins + (value bin)]: OpenCV's 2-D histogram of hue and that
        channel is the 3-D one (OpenCV back-projects 3-D histograms wrongly)."""
        s_lut, v_lut = self._sv_luts
        return [hsv, cv2.add(cv2.LUT(hsv[..., 1], s_lut), cv2.LUT(hsv[..., 2], v_lut))]

    def _ranges(self) -> tuple[list[int], list[int]]:
        n = (self.s_bins if self.channels == "hs" else 1) * self.v_bins
        return [self.h_bins, n], [0, 180, 0, n]

    def _backproject(self, hsv: np.ndarray, valid: np.ndarray) -> np.ndarray:
        bp = cv2.calcBackProject(self._planes(hsv), [0, 3], self._hist, self._ranges()[1], 1)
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
        skin_in = cv2.bitwise_and(mask, self._skin(small) if skin is None else skin)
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
                r = hist / (hist + self.ratio_bg * bg * (nf / nb) ** self.ratio_prior + 1.0)
                # scale so that the target's median pixel maps to 255 (not its rarest, least shared colour)
                order = np.argsort(r, axis=None)
                cum = np.cumsum(hist.ravel()[order])
                rq = float(r.ravel()[order][min(np.searchsorted(cum, self.ratio_q * cum[-1]), len(order) - 1)])
                hist = (np.minimum(r / max(rq, 1e-6), 1.0) * 255.0).astype(np.float32)
        else:
            cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
        self._hist = hist
        bp = self._backproject(hsv, valid)
        self._ref_density = max(self._density(bp, (x, y, w, h)), 1e-3)

    def _calc_hist(self, hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
        bins, ranges = self._ranges()
        hist = cv2.calcHist(self._planes(hsv), [0, 3], mask, bins, ranges)
        if self.v_bins > 1:  # neighbouring value bins share counts, so a bin edge does not split one shading
            h = hist.reshape(-1, self.v_bins)
            p = np.pad(h, ((0, 0), (1, 1)), mode="edge")
            hist = (0.25 * p[:, :-2] + 0.5 * p[:, 1:-1] + 0.25 * p[:, 2:]).reshape(bins).astype(np.float32)
        return hist

    def _place(self, center: np.ndarray, size: np.ndarray, fresh: bool = True) -> None:
        self._center = np.asarray(center, dtype=np.float64)
        self._size = np.asarray(size, dtype=np.float64)
        self._since_place = 0 if fresh else self._since_place + 1

    @staticmethod
    def _box(c: np.ndarray, s: np.ndarray, scale: float, full_shape) -> np.ndarray:
        """The box of centre ``c`` and size ``s`` (work coords) in full-frame pixels, clipped to the frame."""
        box = np.array([c[0] - s[0] / 2, c[1] - s[1] / 2, c[0] + s[0] / 2, c[1] + s[1] / 2]) / scale
        H, W = full_shape[:2]
        return np.clip(box, [0, 0, 0, 0], [W, H, W, H]).astype(np.float64)

    def step(self, frame: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
        if hint is not None and not np.isfinite(np.asarray(hint, dtype=np.float64)).all():
            hint = None  # a box-file row with no hand: start from the skin detector instead
        scale, small, hsv, valid = downscaled_hsv(frame, self.work_width, self.s_min, self.v_min, self.v_max)
        Hs, Ws = self._small_shape = small.shape[:2]
        weight = self._motion_weight(small) if self.hand_refine else None
        first = self._t == 0
        self._t += 1

        def out(hand=None, fresh: bool = False) -> np.ndarray:
            if self.hand_refine:
                return self._hand_out(hand, scale, frame.shape, fresh)
            return self._box(self._center, self._size, scale, frame.shape)

        if self._hist is None:
            skin = start = None
            if first and hint is not None:
                center, size = start = self._start_from_hint(hint, scale)
            else:
                skin = self._skin(small)
                found = self._detect(small, skin, weight)
                if found is None:  # nothing yet: a centred box of the largest size, retry next frame
                    self.lost = True
                    hi = self._size_bounds(small.shape)[1]
                    self._place(np.array([Ws / 2, Hs / 2]), np.array([hi, hi]))
                    return out()
                center, size = found
            self._learn(hsv, valid, small, center, size, skin)
            self._place(center, size)
            self.lost = False
            if self.hand_refine:
                self._set_entry(center, size, small.shape)
                if start is None:  # the hand inside the detected blob (a hint box is the hand box already)
                    start = self._extract_hand(self._backproject(hsv, valid), self._window(center, size, small.shape))
                return out(start, fresh=True)
            if self._hint_size is not None:  # calibrate: CamShift's own size for this target vs the hint's
                bp = self._backproject(hsv, valid)
                _, (_, _, cw, ch) = cv2.CamShift(bp, self._window(center, size, small.shape), self._criteria)
                if cw >= 2 and ch >= 2:
                    self._size_ratio = np.clip(size / np.array([cw, ch], dtype=np.float64), 0.25, 4.0)
            return out()

        bp0 = self._backproject(hsv, valid)  # the lost test and re-detection use the un-weighted one
        bp = bp0 if weight is None else cv2.multiply(bp0, weight, scale=1.0 / 255.0)
        rot, (nx, ny, nw, nh) = cv2.CamShift(bp, self._window(self._center, self._size, small.shape), self._criteria)
        (cx, cy), _, _ = rot
        if (nw < 2 or nh < 2 or not (0 <= cx < Ws and 0 <= cy < Hs)
                or self._density(bp0, (nx, ny, nw, nh)) < self.min_mass * self._ref_density):
            found = self._redetect(small, bp0, weight)
            self.lost = found is None
            if found is None or not self.hand_refine:
                return out()
            return out(self._extract_hand(bp, self._window(*found, small.shape), bp0), fresh=True)
        self.lost = False
        k = self._since_place + 1  # warm-up: a running mean over the frames since the (re)start
        a = min(self.size_smoothing, k / (k + 1.0))
        if self.hand_refine:  # CamShift's own window, not the hand box, is tracked
            blob_hi = self.blob_max * min(Hs, Ws)
            if self._hint_size is not None:
                blob_hi = max(blob_hi, 1.5 * self._size_bounds(small.shape)[1])
            size = np.clip(a * self._size + (1 - a) * np.array([nw, nh], dtype=np.float64), 2.0, blob_hi)
            self._place(np.array([cx, cy]), size, fresh=False)
            return out(self._extract_hand(bp, (nx, ny, nw, nh), bp0))
        b = min(self.center_smoothing, k / (k + 1.0))
        raw = np.array([nw, nh], dtype=np.float64) * self._size_ratio
        size = np.clip(a * self._size + (1 - a) * raw, *self._size_bounds(small.shape))
        self._place(b * self._center + (1 - b) * np.array([cx, cy]), size, fresh=False)
        return out()
