"""The learned ``mediapipe`` tracker beside ``camshift``, for benchmarks/tracking_iou.py (which imports this and
writes both into benchmarks/tracking_iou.md). Runnable alone for the real-clip and stream part:

    python benchmarks/tracking_real.py

* synthetic set: IoU against the ground-truth hand boxes and the fraction of frames where a hand was found;
* real clip tests/data/box.mp4 (640×480, 455 frames) against tests/data/box_hands.csv: IoU, frames with
  IoU > 0.5, ms/frame (tracker ``step`` only);
* stream: ``OnlinePredictor`` on the same clip, frame by frame (decode excluded from ``total``, as
  ``manipred stream`` reports it), with ``hog`` and ``efficientnet_lite0`` bf16 (random init: weights do not
  change the cost) and an untrained LSTM (proj 64, hidden 64); frames/s = frames / wall time of the loop.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as benchmarks/stream_latency.py: no spinning workers

import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from manipred.core import registry  # noqa: E402
from manipred.features.cache import CropConfig  # noqa: E402
from manipred.data.video import iter_frames  # noqa: E402
from manipred.models.network import ManipulationNet  # noqa: E402
from manipred.apps.online.predictor import NetStepper, OnlinePredictor  # noqa: E402
from manipred.features.tracking.evaluate import box_iou  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "tests" / "data" / "box.mp4"
REF = REPO / "tests" / "data" / "box_hands.csv"
CLASSES = ["box/open", "box/close", "box/move", "box/shake", "box/pour"]


def real_clip(frames, ref, tracker, first_hint: bool = False) -> dict:
    tr = registry.build("tracker", tracker)
    boxes, ts = [], []
    c0 = time.process_time()
    for t, f in enumerate(frames):
        t0 = time.perf_counter()
        boxes.append(tr.step(f, ref[0] if first_hint and t == 0 else None))
        ts.append(time.perf_counter() - t0)
    cpu = time.process_time() - c0
    iou = box_iou(np.asarray(boxes), ref)
    return {"iou": float(iou.mean()), "frac50": float((iou > 0.5).mean()), "ms": 1e3 * float(np.mean(ts)),
            "p95": 1e3 * float(np.percentile(ts, 95)), "cpu_ms": 1e3 * cpu / len(frames),
            "detections": getattr(tr, "detections", None)}


def stream(frames, tracker, backbone, n: int | None = None, warmup: int = 5) -> dict:
    torch.manual_seed(0)
    bb = registry.build("backbone", backbone)
    net = ManipulationNet(bb.feature_dim, len(CLASSES), 4, {"name": "lstm", "proj": 64, "hidden": 64},
                          {"action": "action", "force": "force"}).eval()
    pred = OnlinePredictor(NetStepper(net, torch.device("cpu")), registry.build("tracker", tracker), bb, CLASSES,
                           crop=CropConfig(scale=1.6))
    use = frames if n is None else frames[:warmup + n]
    for f in use[:warmup]:
        pred.step(f)
    tot, t0, c0 = [], time.perf_counter(), time.process_time()
    for f in use[warmup:]:
        tot.append(pred.step(f).latency_ms["total"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"frames": len(tot), "fps": len(tot) / wall, "p50": float(np.percentile(tot, 50)),
            "p95": float(np.percentile(tot, 95)), "cpu_ms": 1e3 * cpu / len(tot)}


def learned_section(clips=None, cs_none=None, cs_first=None) -> list[str]:
    """Markdown lines of the learned tracker's results (synthetic rows only when ``clips`` are given)."""
    from tracking_iou import run  # noqa: PLC0415 - benchmarks/ is the script folder

    lines = ["## The learned tracker (`mediapipe`) beside `camshift`", ""]
    torch.set_num_threads(max(1, torch.get_num_threads()))
    if clips is not None:
        mp = run({}, clips, "none", tracker=registry.build("tracker", "mediapipe"))
        print(f"synthetic mediapipe IoU {mp['iou']:.3f} >0.5 {mp['frac50']:.3f} present {mp['present']:.3f}",
              flush=True)
        lines += ["Synthetic set (as above; `mediapipe` uses no hint): mean IoU / frames IoU > 0.5 / frames where a "
                  "hand was found / ms per frame.", "",
                  "| tracker | IoU | >0.5 | hand found | ms/frame |", "|---|---|---|---|---|",
                  f"| camshift, no hint | {cs_none['iou']:.3f} | {cs_none['frac50']:.3f} | – | {cs_none['ms']:.2f} |",
                  f"| camshift, first box | {cs_first['iou']:.3f} | {cs_first['frac50']:.3f} | – | "
                  f"{cs_first['ms']:.2f} |",
                  f"| mediapipe | {mp['iou']:.3f} | {mp['frac50']:.3f} | {mp['present']:.3f} | {mp['ms']:.2f} |", ""]
    frames = list(iter_frames(CLIP))
    ref = np.loadtxt(REF, delimiter=",", skiprows=1)[:, 1:5]
    rows = {"camshift, no hint": real_clip(frames, ref, "camshift"),
            "camshift, first reference box": real_clip(frames, ref, "camshift", first_hint=True),
            "mediapipe": real_clip(frames, ref, "mediapipe")}
    for k, r in rows.items():
        print(f"real clip {k}: IoU {r['iou']:.3f} >0.5 {r['frac50']:.3f} {r['ms']:.2f} ms", flush=True)
    lines += [f"Real clip `tests/data/box.mp4` (640×480, {len(frames)} frames, a hand is visible in all of them) "
              "against `tests/data/box_hands.csv` (how it was made: tests/data/NOTICE.md). ms/frame: "
              "`tracker.step` only, wall-clock mean and p95, and the process's CPU time per frame (what the "
              "frame costs, independent of how many other jobs share the cores).", "",
              "| tracker | mean IoU | frames IoU > 0.5 | ms/frame (p95) | CPU ms/frame | detector runs |",
              "|---|---|---|---|---|---|"]
    for k, r in rows.items():
        lines.append(f"| {k} | {r['iou']:.3f} | {r['frac50']:.1%} | {r['ms']:.1f} ({r['p95']:.1f}) | "
                     f"{r['cpu_ms']:.1f} | {r['detections'] if r['detections'] is not None else '–'} |")
    runs = [("camshift + hog", "camshift", "hog", None), ("mediapipe + hog", "mediapipe", "hog", None),
            ("mediapipe + efficientnet_lite0 bf16", "mediapipe",
             {"name": "efficientnet_lite0", "pretrained": False, "precision": "bf16"}, 150)]
    lines += ["", f"Stream (`OnlinePredictor.step` per frame on box.mp4, 640×480, torch threads "
              f"{torch.get_num_threads()}; `total` = track + crop + backbone + model, decode excluded):", "",
              "| tracker + backbone | frames | frames/s | p50 ms | p95 ms | CPU ms/frame |", "|---|---|---|---|---|---|"]
    for label, trk, bb, n in runs:
        r = stream(frames, trk, bb, n)
        print(f"stream {label}: {r['fps']:.1f} fps p95 {r['p95']:.1f} ms", flush=True)
        lines.append(f"| {label} | {r['frames']} | {r['fps']:.1f} | {r['p50']:.1f} | {r['p95']:.1f} | "
                     f"{r['cpu_ms']:.1f} |")
    from manipred.features.backbones.torch_common import native_bf16

    if not native_bf16(torch.device("cpu")):
        lines += ["", "This CPU has neither AVX-512 BF16 nor AMX: bf16 matrix products are emulated, so the bf16 "
                  "row measures the emulation, not the backbone."]
    return lines


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    load0 = os.getloadavg()[0]
    out = learned_section()
    print("\n".join(out))
    print(f"\nload average (1 min): {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end")
