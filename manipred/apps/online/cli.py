"""``manipred stream`` (streaming prediction) and ``manipred export`` (ONNX). stream writes one JSON line per
processed frame, to ``--jsonl FILE`` or stdout::

    {"frame": 12, "time": 0.4, "label": "cup/drink", "probabilities": {...}, "entropy": 0.93,
     "forces": {"ring": 0.1, ...} | null, "converged": true, "decision_frame": 11, "decision_label": "cup/drink",
     "confidence": 0.91, "threshold": 0.87, "box": [x0, y0, x1, y1], "hand_visible": true,
     "latency_ms": {"decode", "track", "crop", "backbone", "model", "total"}, "dropped": 0}

``frame`` and ``decision_frame`` index the *source*; ``time`` is frame / fps for files, wall clock since the start
for cameras; ``latency_ms.total`` is track..model, ``decode`` the source read; ``dropped`` the running total.

A file is processed frame by frame (outputs equal offline ones). A camera, or a file with ``--realtime``, never
queues up: the predictor gets the *newest* frame and the others are dropped, so the recurrent model sees a lower
frame rate than it was trained on. Outputs go to temp files renamed at the end (a crash leaves no half file).
"""
from __future__ import annotations

import contextlib
import itertools
import json
import sys
import threading
import time
from typing import Iterator, NamedTuple, Optional, Union

import numpy as np
from jsonargparse import ArgumentParser

from manipred.core.errors import ConfigError, DataError
from manipred.core.io import atomic_path


def _parser(prog: str, description: str) -> ArgumentParser:
    return ArgumentParser(prog=f"manipred {prog}", description=description, exit_on_error=True)


class _Frame(NamedTuple):
    index: int
    image: np.ndarray
    time: float
    dropped: int
    decode_ms: float


def _timed_read(src) -> tuple[np.ndarray | None, float]:
    """The next frame (None at the end) and how long reading it took, in ms."""
    t0 = time.perf_counter()
    img = src.read()
    return img, (time.perf_counter() - t0) * 1e3


def read_all(src) -> Iterator[_Frame]:
    """Every frame in order (files without --realtime)."""
    fps = src.fps or 30.0
    for i in itertools.count():
        img, ms = _timed_read(src)
        if img is None:
            return
        yield _Frame(i, img, i / fps, 0, ms)


def read_paced(src) -> Iterator[_Frame]:
    """A file played in real time at its fps: frame i arrives at i/fps after the start; each request gets the
    newest frame that has arrived (waiting if none is new), skipping and counting the others."""
    fps = src.fps or 30.0
    nxt, dropped, start = 0, 0, time.perf_counter()
    while True:
        arrived = int((time.perf_counter() - start) * fps)  # newest frame index that exists by now
        while nxt < arrived:  # skip the frames we were too slow for
            if src.read() is None:
                return
            nxt, dropped = nxt + 1, dropped + 1
        time.sleep(max(0.0, start + nxt / fps - time.perf_counter()))
        img, ms = _timed_read(src)
        if img is None:
            return
        yield _Frame(nxt, img, nxt / fps, dropped, ms)
        nxt += 1


class LatestFrameReader:
    """Live source: a thread reads frames as the camera delivers them into a one-frame slot; ``__iter__`` takes
    the newest (blocking until a new one arrives). Frames overwritten before being taken are dropped."""

    def __init__(self, src) -> None:
        self.src, self.cond, self.stop = src, threading.Condition(), threading.Event()
        self.slot: tuple[int, np.ndarray, float, float] | None = None
        self.seen = self.taken = 0
        self.ended, self.start = False, time.perf_counter()
        self.thread = threading.Thread(target=self._run, name="manipred-camera", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                img, ms = _timed_read(self.src)
                if img is None:
                    break
                with self.cond:
                    self.slot = (self.seen, img, time.perf_counter() - self.start, ms)
                    self.seen += 1
                    self.cond.notify()
        finally:
            with self.cond:
                self.ended = True
                self.cond.notify()

    def __iter__(self) -> Iterator[_Frame]:
        while True:
            with self.cond:
                while self.slot is None and not self.ended:
                    self.cond.wait(0.5)
                if self.slot is None:
                    return
                index, img, t, ms = self.slot
                self.slot = None
                self.taken += 1
                dropped = index + 1 - self.taken
            yield _Frame(index, img, t, dropped, ms)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)


def _open_source(source: str, fps: float):
    """``open_source`` without OpenCV's own warnings on stderr (the DataError says what went wrong)."""
    import cv2

    from manipred.data.video import open_source

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        return open_source(source, fps=fps)
    finally:
        cv2.utils.logging.setLogLevel(level)


def _load_boxes(path: str) -> np.ndarray:
    """Hint boxes x0,y0,x1,y1[,visible] per frame; empty coordinates or visible 0 give a NaN row (no hand)."""
    try:
        with open(path) as f:
            header = [h.strip() for h in f.readline().split(",")]
        arr = np.genfromtxt(path, delimiter=",", skip_header=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise DataError(f"{path}: cannot read boxes (expected a CSV with header x0,y0,x1,y1: {e})") from None
    if arr.shape[1] < 4:
        raise DataError(f"{path}: boxes need 4 columns x0,y0,x1,y1, got {arr.shape[1]}")
    boxes = arr[:, :4].copy()
    if "visible" in header:
        boxes[arr[:, header.index("visible")] == 0] = np.nan
    return boxes


def stream(argv: list[str]) -> int:
    p = _parser("stream", "Predict actions and finger forces frame by frame from a video file or a camera.")
    p.add_argument("--ckpt", required=True, help="a manipred fit checkpoint (model.ckpt)")
    p.add_argument("--source", required=True, help="video file, frame folder, or camera:N")
    p.add_argument("--jsonl", default=None, help="write one JSON line per frame here (default: stdout)")
    p.add_argument("--video", default=None, help="also write an overlay video (mp4) here")
    p.add_argument("--object", default=None, help="the object being manipulated (restricts the classes when the "
                                                  "model was trained with label_space: object)")
    p.add_argument("--realtime", action="store_true",
                   help="play a file at its fps and drop frames when slower (cameras always do)")
    p.add_argument("--max-frames", "--max_frames", type=Optional[int], default=None, help="stop after N frames")
    p.add_argument("--boxes", default=None, help="hint boxes CSV (x0,y0,x1,y1 per frame) for the tracker")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N] for the backbone and model")
    p.add_argument("--precision", default=None, help="backbone precision: fp32, bf16, bf16-autocast, auto (bf16 "
                                                     "where the device computes it natively)")
    p.add_argument("--decision", type=Optional[Union[str, dict]], default=None,
                   help="a decision rule with every parameter given, e.g. '{name: stable, k: 5, threshold: 0.5}' "
                        "(default: the rule tuned by fit and stored in the checkpoint)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of frame folders / sources without one")
    p.add_argument("--threads", type=Optional[int], default=None,
                   help="torch intra-op threads for the backbone (default: torch's; 1 is often fastest for one "
                        "patch on busy cores, see benchmarks/stream_latency.md)")
    a = p.parse_args(argv)
    if a.threads is not None:
        if a.threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {a.threads}")
        import torch

        torch.set_num_threads(a.threads)
    if a.max_frames is not None and a.max_frames < 1:
        raise ConfigError(f"--max-frames must be >= 1, got {a.max_frames}")
    from manipred.apps.online.overlay import OverlayRenderer, OverlayWriter
    from manipred.apps.online.predictor import OnlinePredictor

    hints = _load_boxes(a.boxes) if a.boxes else None
    source_index: list[int] = []  # per processed frame, its index in the source
    totals: list[float] = []
    dropped, interrupted = 0, False
    with contextlib.ExitStack() as stack:  # on an error every output's temp file is removed
        src = _open_source(a.source, a.fps)  # first: a source that cannot open fails before the model loads
        stack.callback(src.release)
        pred = OnlinePredictor.from_checkpoint(a.ckpt, device=a.device, precision=a.precision,
                                               decision=a.decision)
        pred.fps = src.fps or a.fps
        pred.reset(a.object)
        if str(a.source).strip().startswith("camera:"):
            frames = LatestFrameReader(src)
            stack.callback(frames.close)
        else:
            frames = read_paced(src) if a.realtime else read_all(src)
        out = stack.enter_context(open(stack.enter_context(atomic_path(a.jsonl)), "w")) if a.jsonl else sys.stdout
        video = stack.enter_context(OverlayWriter(a.video, src.fps)) if a.video else None
        renderer = OverlayRenderer(pred.class_names, pred.fingers) if a.video else None
        t_start = time.perf_counter()
        try:
            for fr in frames:
                hint = hints[fr.index] if hints is not None and fr.index < len(hints) else None
                fp = pred.step(fr.image, hint, time_s=fr.time)
                source_index.append(fr.index)
                rec = fp.to_json()
                rec.update(frame=fr.index, latency_ms={"decode": round(fr.decode_ms, 3), **rec["latency_ms"]},
                           dropped=fr.dropped)
                if fp.decision_frame is not None:
                    rec["decision_frame"] = source_index[fp.decision_frame]
                print(json.dumps(rec, separators=(",", ":")), file=out, flush=out is sys.stdout)
                if video is not None:
                    fp.frame, fp.decision_frame = fr.index, rec["decision_frame"]
                    video.write(renderer.render(fr.image, fp, fr.dropped))
                totals.append(fp.latency_ms["total"])
                dropped = fr.dropped
                if a.max_frames is not None and len(totals) >= a.max_frames:
                    break
        except KeyboardInterrupt:
            interrupted = True  # the normal way to end a camera stream: keep what was written
        if not totals:
            raise DataError(f"{a.source}: no frames could be read")
    wall, n = time.perf_counter() - t_start, len(totals)
    dec = pred.decision
    decision = (f"decided {pred.class_names[dec.decision_label]} at frame {source_index[dec.frame]} "
                f"({pred.rule.name} rule)" if dec.converged else f"no decision ({pred.rule.name} rule)")
    wrote = ", ".join(x for x in (a.jsonl, a.video) if x)
    p50, p95 = np.percentile(totals, [50, 95])
    print(f"streamed {n} frames{' (interrupted)' if interrupted else ''}, dropped {dropped}, "
          f"{n / wall:.1f} frames/s, latency p50 {p50:.1f} ms p95 {p95:.1f} ms; {decision}"
          + (f" -> {wrote}" if wrote else ""), file=sys.stderr)
    return 0


def export(argv: list[str]) -> int:
    p = _parser("export", "Export the streaming model (one frame step with explicit recurrent state) to ONNX.")
    p.add_argument("--ckpt", required=True, help="a manipred fit checkpoint (model.ckpt)")
    p.add_argument("--out", required=True, help="the .onnx file to write")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset version")
    a = p.parse_args(argv)
    from manipred.apps.online.export import export_onnx

    meta = export_onnx(a.ckpt, a.out, opset=a.opset)
    print(f"wrote {a.out}: inputs {', '.join(meta['inputs'])}; outputs {', '.join(meta['outputs'])} "
          f"({meta['encoder']}, {meta['feature_dim']}-d features, {meta['n_classes']} classes)")
    return 0
