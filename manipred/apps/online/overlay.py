"""The overlay video of ``manipred stream --video``: each frame (scaled up to at least ``MIN_HEIGHT`` px so small
clips stay readable) with the hand box, a side panel (top actions, finger forces, decision, the rule's confidence
against its threshold) and a green border for ``FLASH_FRAMES`` frames from the decision."""
from __future__ import annotations

import os
import tempfile
from collections import deque
from pathlib import Path

import cv2
import numpy as np

from manipred.core.contract import split_class
from manipred.core.errors import DataError

MIN_HEIGHT = 360
PANEL_W = 300
FLASH_FRAMES = 12
HISTORY = 120
FONT = cv2.FONT_HERSHEY_SIMPLEX
GREEN, WHITE, GREY, YELLOW, BLUE = (80, 220, 80), (255, 255, 255), (140, 140, 140), (0, 215, 255), (230, 160, 60)


def _palette(n: int) -> list[tuple[int, int, int]]:
    n = max(n, 1)
    hsv = np.stack([np.linspace(0, 179, n, endpoint=False), np.full(n, 200), np.full(n, 235)], 1).astype(np.uint8)[None]
    return [tuple(int(v) for v in c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0]]


def _text(img, s, org, scale=0.5, color=WHITE, thick=1) -> None:
    cv2.putText(img, s, org, FONT, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, s, org, FONT, scale, color, thick, cv2.LINE_AA)


class OverlayRenderer:
    """Draws one overlay frame per ``FramePrediction``, keeping a short history for the confidence strip."""

    def __init__(self, class_names: list[str], fingers: list[str]) -> None:
        self.class_names, self.fingers = list(class_names), list(fingers)
        self.colors = _palette(len(self.class_names))
        self.history: deque[tuple[int, int, float]] = deque(maxlen=HISTORY)  # (frame, label index, confidence)

    def render(self, frame_bgr: np.ndarray, pred, dropped: int = 0) -> np.ndarray:
        h, w = frame_bgr.shape[:2]
        s = max(1.0, MIN_HEIGHT / h)
        vid = frame_bgr.copy() if s == 1 else cv2.resize(
            frame_bgr, (int(round(w * s)), int(round(h * s))),
            interpolation=cv2.INTER_NEAREST if s >= 2 else cv2.INTER_LINEAR)
        H, W = vid.shape[:2]
        x0, y0, x1, y1 = (int(round(v * s)) for v in pred.box[:4])
        colour = self.colors[int(np.argmax(pred.probs))]
        seen = getattr(pred, "hand_visible", True)  # if not, a thin grey box where the hand was last seen
        cv2.rectangle(vid, (x0, y0), (x1, y1), colour if seen else GREY, 2 if seen else 1)
        _text(vid, pred.label if seen else "NO HAND", (max(x0, 2), max(y0 - 6, 14)), 0.5, colour if seen else YELLOW)
        if pred.converged and pred.frame - pred.decision_frame < FLASH_FRAMES:
            cv2.rectangle(vid, (0, 0), (W - 1, H - 1), GREEN, 8)
            _text(vid, "CONVERGED", (12, 32), 0.9, GREEN, 2)

        panel = np.full((H, PANEL_W, 3), 32, np.uint8)
        y = 22
        _text(panel, f"frame {pred.frame}  t={pred.time:.2f}s", (10, y), 0.5)
        if dropped:
            _text(panel, f"dropped {dropped}", (190, y), 0.45, YELLOW)
        y += 24
        _text(panel, "actions", (10, y), 0.5, GREY)
        for name, p in pred.top(3):
            y += 26
            bw = int(round(p * (PANEL_W - 20)))
            cv2.rectangle(panel, (10, y - 14), (PANEL_W - 10, y + 4), (60, 60, 60), -1)
            cv2.rectangle(panel, (10, y - 14), (10 + bw, y + 4), self.colors[self.class_names.index(name)], -1)
            _text(panel, f"{split_class(name)[1]} {p:.2f}", (14, y), 0.5)
        y += 28
        _text(panel, f"entropy {pred.entropy:.2f} nats", (10, y), 0.45, GREY)
        if pred.confidence is not None and pred.threshold is not None:
            y += 20
            _text(panel, f"confidence {pred.confidence:.2f} / threshold {pred.threshold:.2f}", (10, y), 0.45,
                  GREEN if pred.confidence >= pred.threshold else YELLOW)
        y += 26
        decided = f"DECIDED {split_class(pred.decision_label)[1]} @ {pred.decision_frame}" if pred.converged else ""
        _text(panel, decided or "deciding...", (10, y), 0.55, GREEN if pred.converged else YELLOW)
        y += 16
        if pred.forces is not None:
            _text(panel, "forces", (10, y + 14), 0.5, GREY)
            top, bottom = y + 30, min(H - 80, y + 30 + 90)
            slot = (PANEL_W - 20) // max(len(self.fingers), 1)
            for j, (f, v) in enumerate(zip(self.fingers, pred.forces)):
                v = float(np.clip(v, 0, 1))
                bx = 10 + j * slot + 8
                cv2.rectangle(panel, (bx, top), (bx + slot - 16, bottom), (60, 60, 60), -1)
                cv2.rectangle(panel, (bx, bottom - int(round(v * (bottom - top)))), (bx + slot - 16, bottom), BLUE, -1)
                _text(panel, f[:7], (bx - 4, bottom + 13), 0.4)
                _text(panel, f"{v:.2f}", (bx, top - 3), 0.38)
        self._strip(panel, pred, H)
        return np.concatenate([vid, panel], axis=1)

    def _strip(self, panel, pred, H) -> None:
        """The rule's confidence over the last HISTORY frames (bars coloured by label; the top probability where
        a frame has none), its threshold as a yellow line, the decision frame as a white line."""
        conf = float(np.max(pred.probs)) if pred.confidence is None else float(pred.confidence)
        self.history.append((pred.frame, int(np.argmax(pred.probs)), float(np.clip(conf, 0.0, 1.0))))
        top, bottom, left, width = H - 40, H - 8, 10, PANEL_W - 20
        cv2.rectangle(panel, (left, top), (left + width, bottom), (50, 50, 50), -1)
        px = width / HISTORY
        first = self.history[0][0]
        for fr, lab, p in self.history:
            xa = left + int((fr - first) * px)
            cv2.rectangle(panel, (xa, bottom - int(p * (bottom - top))), (xa + max(int(px), 1), bottom),
                          self.colors[lab], -1)
        if pred.threshold is not None and 0.0 <= pred.threshold <= 1.0:
            yt = bottom - int(round(pred.threshold * (bottom - top)))
            cv2.line(panel, (left, yt), (left + width, yt), YELLOW, 1)
        if pred.decision_frame is not None and pred.decision_frame >= first:
            xd = left + int((pred.decision_frame - first) * px)
            cv2.line(panel, (xd, top - 4), (xd, bottom), WHITE, 2)
        _text(panel, "confidence vs threshold", (left, top - 6), 0.4, GREY)


class OverlayWriter:
    """mp4 writer opened on the first frame, into a temp file that the ``with`` block renames onto ``path`` when
    it ends normally and removes when it raises. The temp name ends in .mp4: OpenCV picks the container by it."""

    def __init__(self, path: str | Path, fps: float) -> None:
        self.path, self.fps = Path(path), float(fps) if fps and fps > 0 else 30.0
        self.tmp: Path | None = None
        self.writer: cv2.VideoWriter | None = None

    def __enter__(self) -> "OverlayWriter":
        return self

    def write(self, img: np.ndarray) -> None:
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=".tmp.mp4")
            os.close(fd)
            self.tmp = Path(tmp)
            h, w = img.shape[:2]
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self.writer.isOpened():
                raise DataError(f"{self.path}: cannot write the overlay video (OpenCV has no mp4v encoder)")
        self.writer.write(img)

    def __exit__(self, exc_type, *exc) -> None:
        if self.writer is not None:
            self.writer.release()
        if self.tmp is None:
            return
        if exc_type is not None:
            self.tmp.unlink(missing_ok=True)
            return
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp makes 0600 files
        os.replace(self.tmp, self.path)
