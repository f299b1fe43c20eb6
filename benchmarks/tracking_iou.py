"""Hand-tracking accuracy and speed: ``camshift`` (and its variants) on the procedural synthetic benchmark, and
the learned ``mediapipe`` tracker beside it on the synthetic set, on the real clip and in the stream.

    python benchmarks/tracking_iou.py [--data /tmp/manipred_tracking_iou] [--preset quickstart]
                                      [--out benchmarks/tracking_iou.md] [--skip-variants]

The learned tracker's part (``benchmarks/tracking_real.py``): the synthetic set (IoU and how often it finds a
hand at all), the real clip tests/data/box.mp4 against its reference boxes tests/data/box_hands.csv (IoU, frames
with IoU > 0.5, ms/frame at 640×480) and ``OnlinePredictor`` frames/s and p95 latency on that clip with
``hog`` and ``efficientnet_lite0`` bf16. ``--skip-variants`` leaves out the camshift ablation rows (they take
most of the time) and keeps only camshift's defaults beside the learned tracker.

Generates (or reuses: the folder is named after a hash of the generator's source) the synthetic ``--preset``
set under ``--data`` and runs each
tracker variant over every clip, twice: without a hint (the tracker starts itself from skin colour) and with
the first frame's ground-truth box as the hint. Figures: mean IoU vs the ground-truth hand box over all frames,
the fraction of frames with IoU > 0.5, and ms/frame (tracking only, video decoding excluded) at the set's
native size and with the frames upscaled to 320×240. Variants, all measured in the same run:

* ``previous``: ``hand_refine=False`` -- the tracker as it was before the hand steps (CamShift centroid box
  sized from the hint / the skin blob: includes the bare forearm);
* ``current``: the defaults (hand box at the blob's end away from the arm's entry, ratio histogram, motion);
* ablations of the current one: ``ratio_hist=False``, ``motion=0``.
"""
from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from manipred.data import synth
from manipred.data.manifest import load_dataset, read_boxes
from manipred.data.video import read_frames
from manipred.core.errors import ConfigError
from manipred.features.tracking.camshift import CamShiftTracker
from manipred.features.tracking.evaluate import box_iou

VARIANTS = {
    "previous (hand_refine=False)": dict(hand_refine=False),
    "current (defaults)": {},
    "current, ratio_hist=False": dict(ratio_hist=False),
    "current, motion=0": dict(motion=0.0),
    "current, v_bins=1 (hue × saturation only)": dict(v_bins=1),
}

NOTES = """Notes (written with the script, from the runs that tuned it):

* Subject s04 (dark skin on a dark wooden table) shares the table's hue and saturation: with a hue ×
  saturation histogram (``v_bins=1``) the back-projection covers the table and the box stays where the hand
  was. The value channel (``v_bins``, default 12, neighbouring value bins smoothed) tells them apart by
  brightness. 12 bins were chosen over 4-16 on this set and checked on SynthMAD (`--preset mad`, 5 subjects).
* ``ratio_hist`` is neutral on this set but keeps the real clip shared/data/box.mp4 on the hand (without it
  the box drifts onto the skin-coloured cardboard box the hand holds; tests/test_tracking.py checks that).
* Defaults were picked on this quickstart set (hand_len, hand_thr, motion, v_bins); the regression test in
  tests/test_tracking.py uses the tiny preset."""


def load_clips(root: Path):
    ds = load_dataset(root)
    return [(r.seq_id, read_frames(r.video, r.n_frames), read_boxes(r)) for r in ds.records]


def run(kw: dict, clips, hints: str, resize: tuple[int, int] | None = None, tracker=None) -> dict:
    ious, t_total, n_frames, present = [], 0.0, 0, 0
    for _, frames, gt in clips:
        gt = np.asarray(gt, dtype=np.float64)
        if resize is not None:
            sx, sy = resize[0] / frames.shape[2], resize[1] / frames.shape[1]
            frames = [cv2.resize(f, resize, interpolation=cv2.INTER_LINEAR) for f in frames]
            gt = gt * [sx, sy, sx, sy]
        tr = tracker if tracker is not None else CamShiftTracker(**kw)
        tr.reset()
        out = np.empty_like(gt)
        for t, f in enumerate(frames):
            t0 = time.perf_counter()
            out[t] = tr.step(f, gt[t] if hints == "first" and t == 0 else None)
            t_total += time.perf_counter() - t0
            present += bool(getattr(tr, "hand_present", True))
        n_frames += len(frames)
        ious.append(box_iou(out, gt))
    per = np.concatenate(ious)
    return {"iou": float(per.mean()), "frac50": float((per > 0.5).mean()), "ms": 1e3 * t_total / n_frames,
            "clip_ious": [float(x.mean()) for x in ious], "present": present / n_frames}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="/tmp/manipred_tracking_iou")
    ap.add_argument("--preset", default="quickstart")
    ap.add_argument("--out", default="benchmarks/tracking_iou.md")
    ap.add_argument("--skip-variants", action="store_true", help="only camshift's defaults beside mediapipe")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    # keyed by the generator's source, so a changed renderer gets a fresh folder (synth.json would not differ)
    src = b"".join(f.read_bytes() for f in sorted(Path(synth.__file__).parent.glob("*.py")))
    root = Path(a.data) / f"{a.preset}-{hashlib.sha1(src).hexdigest()[:10]}"
    try:
        synth.generate(a.preset, root, progress=False)
    except ConfigError:  # made by another generator version: regenerate beside it
        root = Path(a.data) / f"{a.preset}-{dt.datetime.now():%Y%m%d%H%M%S}"
        synth.generate(a.preset, root, progress=False)
    clips = load_clips(root)
    H, W = clips[0][1].shape[1:3]
    n = sum(len(c[1]) for c in clips)
    res = {}
    variants = {"current (defaults)": {}} if a.skip_variants else VARIANTS
    for name, kw in variants.items():
        for hints in ("none", "first"):
            res[name, hints] = run(kw, clips, hints)
            print(f"{name:32s} hints={hints:5s} IoU {res[name, hints]['iou']:.3f} "
                  f">0.5 {res[name, hints]['frac50']:.3f} {res[name, hints]['ms']:.3f} ms/frame", flush=True)
    from tracking_real import learned_section  # benchmarks/tracking_real.py

    learned = learned_section(clips, res["current (defaults)", "none"], res["current (defaults)", "first"])
    speed = {}
    for name in ([] if a.skip_variants else ["previous (hand_refine=False)", "current (defaults)"]):
        speed[name] = run(VARIANTS[name], clips[::4], "none", resize=(320, 240))["ms"]
        print(f"{name:32s} 320×240 {speed[name]:.3f} ms/frame", flush=True)
    base = "current (defaults)" if a.skip_variants else "previous (hand_refine=False)"
    lines = [
        "# Hand tracking: camshift on the synthetic benchmark; the learned tracker (mediapipe) beside it",
        "",
        f"Command: `python benchmarks/tracking_iou.py --data {a.data} --preset {a.preset}"
        f"{' --skip-variants' if a.skip_variants else ''}`  ",
        f"Date: {dt.datetime.now():%Y-%m-%d %H:%M}; {platform.processor() or platform.machine()}, "
        f"Python {sys.version.split()[0]}, OpenCV {cv2.__version__}  ",
        f"Data: synth preset `{a.preset}` ({root}): {len(clips)} clips, {n} frames, {W}×{H}; ground truth = "
        f"the hand's box (boxes/<seq_id>.csv).",
        "",
        "IoU: mean over all frames of IoU(tracker box, ground-truth hand box); >0.5: fraction of frames with "
        "IoU > 0.5; ratio: IoU / the previous tracker's IoU in this run. ms/frame: tracking only (decoding "
        "excluded), single process, on a shared 2-core box (timings are noisy).",
        "",
        "| variant | IoU no hint | >0.5 | ratio | IoU first hint | >0.5 | ratio | ms/frame (native) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in variants:
        rn, rf = res[name, "none"], res[name, "first"]
        lines.append(f"| {name} | {rn['iou']:.3f} | {rn['frac50']:.3f} | {rn['iou'] / res[base, 'none']['iou']:.2f} "
                     f"| {rf['iou']:.3f} | {rf['frac50']:.3f} | {rf['iou'] / res[base, 'first']['iou']:.2f} "
                     f"| {(rn['ms'] + rf['ms']) / 2:.2f} |")
    if speed:
        ratio = speed["current (defaults)"] / speed[base]
        lines += ["", "ms/frame at 320×240 (every 4th clip upscaled, no hint): "
                  + ", ".join(f"{k}: {v:.2f}" for k, v in speed.items()) + f" (ratio {ratio:.1f}×)."]
    subs = sorted({sid.split("_")[0] for sid, _, _ in clips})
    lines += ["", "Per subject (mean of per-clip IoU; subjects differ in skin tone, table, sleeve):", "",
              "| variant | hints | " + " | ".join(subs) + " |", "|---|---|" + "---|" * len(subs)]
    shown = (base, "current, v_bins=1 (hue × saturation only)", "current (defaults)")
    for name in dict.fromkeys(n for n in shown if (n, "none") in res):
        for hints in ("none", "first"):
            ci = res[name, hints]["clip_ious"]
            per_sub = [np.mean([v for (sid, _, _), v in zip(clips, ci) if sid.startswith(s + "_")]) for s in subs]
            lines.append(f"| {name} | {hints} | " + " | ".join(f"{v:.3f}" for v in per_sub) + " |")
    lines += ["", NOTES, "", *learned, "",
              f"Load average (1 min) at start {load0[0]:.1f}, at end {os.getloadavg()[0]:.1f} (2 cores shared "
              f"with other jobs)."]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
