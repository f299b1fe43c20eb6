"""The ``hand_refine`` algorithm of the ``camshift`` tracker (its default): a box on the hand, not on the hand and
forearm that the skin colour covers.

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

It shares the colour model, windows and detection of :class:`~manipred.features.tracking.camshift.CamShiftTracker`,
into which :class:`HandRefine` is mixed; its settings are fields of
:class:`~manipred.features.tracking.camshift.CamShiftSettings`.
"""
from __future__ import annotations

import cv2
import numpy as np

from manipred.features.tracking.skin import hand_end


def downscaled_hsv(frame: np.ndarray, work_width: int, s_min: int, v_min: int, v_max: int):
    """(scale, the frame shrunk to ``work_width`` (never enlarged), its HSV, the mask of pixels bright and
    saturated enough to hold hue) — the first step of both algorithms."""
    H, W = frame.shape[:2]
    scale = min(1.0, work_width / float(W)) if work_width > 0 else 1.0
    small = frame if scale == 1.0 else cv2.resize(frame, (max(1, round(W * scale)), max(1, round(H * scale))),
                                                  interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    return scale, small, hsv, cv2.inRange(hsv, (0, s_min, v_min), (180, 255, v_max))


class HandRefine:
    """The hand_refine steps of the camshift tracker (mixed into ``CamShiftTracker``, whose settings,
    colour model and window helpers they use)."""

    def _reset_hand(self) -> None:
        self._bg: np.ndarray | None = None  # running background (float32 grey, work coords), motion cue
        self._entry: np.ndarray | None = None  # where the arm enters the frame (work coords)
        self._hand_c: np.ndarray | None = None  # output hand box centre / size (work coords)
        self._hand_s: np.ndarray | None = None
        self._hand_ratio: float | None = None  # hand length / blob width, calibrated from the hint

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
            hand = hand_end(labels == i, *(int(v) for v in stats[i, :4]), W, H, int(stats[i, 4]))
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
        scale, small, hsv, valid = downscaled_hsv(frame, self.work_width, self.s_min, self.v_min, self.v_max)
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
