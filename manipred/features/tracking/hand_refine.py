"""The ``hand_refine`` algorithm of the ``camshift`` tracker (its default): a box on the hand, not on the hand and
forearm that the skin colour covers (the blob's centroid box is too big and centred toward the wrist).

* ``ratio_hist``: the histogram becomes P(target | colour) against the rest of the frame, so colours shared with
  a large background (a wooden table) fade.
* ``motion``: a running grey background weights the back-projection, so static skin-coloured distractors fade.
* Hand box: the strong back-projection pixels around CamShift's window, along their major axis oriented away
  from the border the arm enters from; of a blob longer than ``hand_len`` × its width only the far end is kept,
  unless the colour runs off the entry border (a bare arm), where CamShift's own window is the box.
"""
from __future__ import annotations

import cv2
import numpy as np


class HandRefine:
    """The hand_refine steps, mixed into ``CamShiftTracker`` (whose settings and helpers they use)."""

    def _reset_hand(self) -> None:
        self._bg: np.ndarray | None = None  # running background (float32 grey, work coords), motion cue
        self._entry: np.ndarray | None = None  # where the arm enters the frame (work coords)
        self._hand_c: np.ndarray | None = None  # output hand box centre / size (work coords)
        self._hand_s: np.ndarray | None = None

    def _motion_weight(self, small: np.ndarray) -> np.ndarray | None:
        """uint8 weight map (255 = moving, (1 - motion) * 255 = static) from a running background (None before
        it has one, or with ``motion=0``), not updated inside the tracked window, so a hand that stops stays
        foreground."""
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

    def _set_entry(self, center: np.ndarray, size: np.ndarray, shape) -> None:
        """The arm enters from the frame border nearest to the starting box."""
        H, W = shape[:2]
        x0, y0 = center - size / 2
        x1, y1 = center + size / 2
        k = int(np.argmin([x0, W - x1, y0, H - y1]))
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
        ell = self.hand_len * width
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
            smooth = not fresh and self._hand_c is not None
            a = self.hand_smoothing
            self._hand_c = c
            self._hand_s = a * self._hand_s + (1 - a) * s if smooth else s
        if self._hand_c is None:
            self._hand_c, self._hand_s = self._center, self._size
        return self._box(self._hand_c, self._hand_s, scale, full_shape)
