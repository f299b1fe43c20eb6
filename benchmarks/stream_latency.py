"""Streaming latency: frames/s and per-frame latency (p50/p95) of ``OnlinePredictor`` on a real 640×480 video.

    python benchmarks/stream_latency.py [--video tests/data/box.mp4] [--threads 2] [--out benchmarks/stream_latency.md]

Per backbone (hog; efficientnet_lite0 fp32 and bf16; vgg16 bf16; CNNs with random init, ``pretrained: false``,
since weights do not change the cost) the full online path runs frame by frame: decode (``FrameSource.read``)
→ camshift track → crop → backbone on one patch → LSTM (proj 64, hidden 64, action + force heads, random init)
step. End to end = decode + track + crop + backbone + model of one frame; frames/s = timed frames / wall time of
the loop. The first ``--warmup`` frames (skin detection, oneDNN primitive creation) are not timed.

Baselines measured in the same run, so every figure has a ratio: a bare ``cv2.VideoCapture`` decode loop
over the whole video, and the bare backbone ``__call__`` on one fixed patch (median of repeated calls).
An ablation row runs the hog path with the model step on the process's 2 threads with oneDNN (what the
predictor avoids, see ``predictor._model_threads``). The load average is recorded at start and end: the
dev box's 2 cores are shared with other jobs, so wall-clock figures are noisy.
"""
from __future__ import annotations

import os

# Before torch/OpenCV load libgomp: idle OpenMP workers sleep instead of spinning. On cores shared with other
# jobs a spinning worker steals the CPU its partner needs (measured: EfficientNet-Lite0 bf16, one patch,
# 2 threads: 42 ms with the default policy vs 14.5 ms passive). Set OMP_WAIT_POLICY yourself to compare.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import datetime as dt
import platform
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from manipred.core import registry
from manipred.features.cache import CropConfig
from manipred.data.video import open_source
from manipred.core.io import write_text
from manipred.models.network import ManipulationNet
from manipred.apps.online.predictor import NetStepper, OnlinePredictor
from manipred.features.tracking.crop import crop_patch

CONFIGS = [  # (label, backbone spec, timed frames, torch threads: None = --threads)
    ("hog", {"name": "hog"}, None, None),
    ("efficientnet_lite0 fp32", {"name": "efficientnet_lite0", "pretrained": False, "precision": "fp32"}, 80, None),
    ("efficientnet_lite0 bf16", {"name": "efficientnet_lite0", "pretrained": False, "precision": "bf16"}, 80, None),
    ("efficientnet_lite0 bf16, 1 thread", {"name": "efficientnet_lite0", "pretrained": False, "precision": "bf16"},
     80, 1),
    ("vgg16 bf16", {"name": "vgg16", "pretrained": False, "precision": "bf16"}, 30, None),
]
STAGES = ("decode", "track", "crop", "backbone", "model")
CLASSES = ["box/open", "box/close", "box/move", "box/shake", "box/pour"]


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a, float), q)) if len(a) else float("nan")


def bare_decode(video: Path) -> dict:
    cap = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    ts = []
    t_start = time.perf_counter()
    while True:
        t = time.perf_counter()
        ok, _ = cap.read()
        if not ok:
            break
        ts.append((time.perf_counter() - t) * 1e3)
    wall = time.perf_counter() - t_start
    cap.release()
    return {"frames": len(ts), "fps": len(ts) / wall, "p50": pct(ts, 50), "p95": pct(ts, 95)}


def bare_backbone(bb, frame: np.ndarray, reps: int) -> float:
    h, w = frame.shape[:2]
    patch = crop_patch(frame, (w / 2 - 60, h / 2 - 60, w / 2 + 60, h / 2 + 60), 192, bb.input_size)[None]
    for _ in range(3):
        bb(patch)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        bb(patch)
        ts.append((time.perf_counter() - t) * 1e3)
    return pct(ts, 50)


def stream(video: Path, bb, warmup: int, frames: int | None, model_threads: int | None) -> dict:
    torch.manual_seed(0)
    net = ManipulationNet(bb.feature_dim, len(CLASSES), 4, {"name": "lstm", "proj": 64, "hidden": 64},
                          {"action": "action", "force": "force"}).eval()
    pred = OnlinePredictor(NetStepper(net, torch.device("cpu"), threads=model_threads),
                           registry.build("tracker", "camshift"), bb, CLASSES, crop=CropConfig(scale=1.6))
    src = open_source(video)
    rows, n = [], 0
    t_loop = None
    try:
        while frames is None or n < warmup + frames:
            if n == warmup:
                t_loop = time.perf_counter()
            t = time.perf_counter()
            img = src.read()
            dec = (time.perf_counter() - t) * 1e3
            if img is None:
                break
            p = pred.step(img)
            if n >= warmup:
                rows.append({"decode": dec, **p.latency_ms, "e2e": dec + p.latency_ms["total"]})
            n += 1
    finally:
        src.release()
    wall = time.perf_counter() - t_loop
    out = {"frames": len(rows), "fps": len(rows) / wall}
    for k in (*STAGES, "total", "e2e"):
        out[k] = (pct([r[k] for r in rows], 50), pct([r[k] for r in rows], 95))
    return out


def machine() -> str:
    try:
        info = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return platform.processor() or platform.machine()
    fields = {}
    for line in info.splitlines():
        k, _, v = line.partition(":")
        fields[k.strip()] = v.strip()
    flags = [f for f in ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile") if f in fields.get("Flags", "").split()]
    return (f"{fields.get('Model name', '?')}; {fields.get('CPU(s)', '?')} logical CPUs "
            f"({fields.get('Thread(s) per core', '?')} thread(s)/core); flags: {', '.join(flags) or 'none of avx512/amx'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", default="tests/data/box.mp4")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--only", nargs="*", default=None, help="labels of CONFIGS to run (default all)")
    ap.add_argument("--out", default="benchmarks/stream_latency.md")
    a = ap.parse_args(argv)
    video = Path(a.video)
    if not video.is_file():
        print(f"{video}: missing", file=sys.stderr)
        return 2
    torch.set_num_threads(a.threads)
    cv2.setNumThreads(a.threads)
    load0, t0 = os.getloadavg(), time.time()
    first = open_source(video).read()
    dec = bare_decode(video)
    print(f"bare decode: {dec['fps']:.0f} frames/s, p50 {dec['p50']:.2f} ms", flush=True)
    results = []
    for label, spec, frames, threads in CONFIGS:
        if a.only and label not in a.only:
            continue
        torch.set_num_threads(threads or a.threads)
        bb = registry.build("backbone", spec)
        bare = bare_backbone(bb, first, 40 if spec["name"] != "vgg16" else 10)
        r = stream(video, bb, a.warmup, frames, model_threads=1)
        r.update(label=label, bare_backbone=bare, load=os.getloadavg()[0])
        results.append(r)
        print(f"{label}: {r['fps']:.1f} frames/s e2e p50 {r['e2e'][0]:.1f} p95 {r['e2e'][1]:.1f} ms "
              f"(backbone {r['backbone'][0]:.1f}, bare {bare:.1f}; model {r['model'][0]:.2f}); load {r['load']:.2f}",
              flush=True)
        del bb
    torch.set_num_threads(a.threads)
    if not a.only or "hog" in a.only:  # ablation: the model step on 2 threads with oneDNN
        bb = registry.build("backbone", "hog")
        r = stream(video, bb, a.warmup, 100, model_threads=None)
        r.update(label=f"hog, model step on {a.threads} threads + oneDNN (ablation)",
                 bare_backbone=bare_backbone(bb, first, 40), load=os.getloadavg()[0])
        results.append(r)
        print(f"{r['label']}: {r['fps']:.1f} frames/s, model p50 {r['model'][0]:.2f} ms", flush=True)
    load1, runtime = os.getloadavg(), time.time() - t0
    write_text(a.out, report(a, dec, results, load0, load1, runtime))
    print(f"wrote {a.out}")
    return 0


def report(a, dec, results, load0, load1, runtime) -> str:
    f = lambda v: f"{v:.1f}" if v >= 1 else f"{v:.2f}"  # noqa: E731
    L = ["# Streaming latency: `OnlinePredictor` end to end on 640×480 video", "",
         f"- command: `python benchmarks/stream_latency.py --threads {a.threads} --warmup {a.warmup}` "
         f"(video `{a.video}`, 455 frames 640×480)",
         f"- machine: {machine()}",
         f"- torch {torch.__version__}, OpenCV {cv2.__version__}, python {platform.python_version()}; "
         f"torch threads {a.threads} (unless the row says otherwise), OpenCV threads {a.threads}, "
         f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}; model step 1 thread without oneDNN (the predictor's default)",
         f"- date {dt.datetime.now():%Y-%m-%d %H:%M}, benchmark runtime {runtime:.0f} s",
         f"- load average (1 min) at start {load0[0]:.2f}, at end {load1[0]:.2f}; per row in the tables"
         + (" — **the 2 cores were shared with other jobs (load > threads): wall-clock figures are pessimistic "
            "and noisy**" if max(load0[0], load1[0]) > a.threads else ""),
         "- path per frame: decode → camshift track → crop (scale 1.6) → backbone (one patch) → LSTM proj 64 / hidden 64 "
         "step with action + force heads (random init; CNNs `pretrained: false`: weights do not change the cost); "
         f"the first {a.warmup} frames are not timed; hog runs the whole video, CNNs the first frames given below",
         "",
         f"Bare decode baseline (`cv2.VideoCapture.read` loop over the whole file): {dec['fps']:.0f} frames/s, "
         f"p50 {dec['p50']:.2f} ms, p95 {dec['p95']:.2f} ms per frame.", "",
         "## End to end", "",
         "e2e = decode + track + crop + backbone + model for one frame (ms); fps = timed frames / loop wall time. "
         "Ratios: fps vs the 30 frames/s goal; e2e p50 vs (bare decode p50 + bare backbone p50), i.e. what the "
         "pipeline adds over its two unavoidable parts.", "",
         "| backbone | frames | fps | fps / 30 | e2e p50 | e2e p95 | p95 ≤ 33 ms | e2e p50 / (bare decode + bare backbone) | load |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        base = dec["p50"] + r["bare_backbone"]
        L.append(f"| {r['label']} | {r['frames']} | {r['fps']:.1f} | {r['fps'] / 30:.2f}× | {f(r['e2e'][0])} | "
                 f"{f(r['e2e'][1])} | {'yes' if r['e2e'][1] <= 33 else 'no (' + f(r['e2e'][1] - 33) + ' ms over)'} | "
                 f"{r['e2e'][0] / base:.2f}× | {r['load']:.2f} |")
    L += ["", "## Per stage (ms, p50 / p95)", "",
          "bare backbone = the backbone's `__call__` on one fixed patch, repeated, median; backbone / bare = the "
          "in-stream backbone p50 over it.", "",
          "| backbone | decode | track | crop | backbone | bare backbone | backbone / bare | model |",
          "|---|---|---|---|---|---|---|---|"]
    for r in results:
        cells = [f"{f(r[k][0])} / {f(r[k][1])}" for k in STAGES]
        L.append(f"| {r['label']} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} | {f(r['bare_backbone'])} | "
                 f"{r['backbone'][0] / r['bare_backbone']:.2f}× | {cells[4]} |")
    L += ["", "## Reading", ""]
    for r in results:
        share = {k: r[k][0] for k in STAGES}
        top = max(share, key=share.get)
        ok = r["fps"] >= 30 and r["e2e"][1] <= 33
        miss = ([f"{r['fps']:.1f} frames/s ({30 - r['fps']:.1f} short of 30)"] if r["fps"] < 30 else []) + \
               ([f"p95 {f(r['e2e'][1])} ms ({f(r['e2e'][1] - 33)} ms over 33)"] if r["e2e"][1] > 33 else [])
        L.append(f"- {r['label']}: " + ("meets the goal (≥ 30 frames/s, p95 ≤ 33 ms)" if ok else
                 f"misses the goal: {' and '.join(miss)}")
                 + f"; the largest stage is {top} ({share[top] / max(r['e2e'][0], 1e-9):.0%} of the e2e p50).")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
