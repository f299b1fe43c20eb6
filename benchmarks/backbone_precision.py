"""fp32 vs bf16 speed and feature agreement of the torch backbones on CPU; HOG speed.

    python benchmarks/backbone_precision.py [--threads 2] [--batch 32] [--runs 3] [--out benchmarks/backbone_precision.md]

Speed: images/s of the backbone's own ``__call__`` (preprocessing included) on one batch of ``--batch`` patches,
median of ``--runs`` timed runs after one warm-up, for precision fp32 / bf16 (model cast) / bf16-autocast; each
also as a ratio vs fp32 measured in the same run. EfficientNet-Lite0 and VGG16 use random init for speed
(weights do not change the cost). Agreement: fp32 vs each bf16 mode on real-looking patches (random square
crops of skimage photos, resized): mean cosine similarity and mean relative L2 error ||a-b||/||a||;
EfficientNet-Lite0 with its real shipped weights, VGG16 with random init (no VGG weights offline).
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from manipred.core import registry
from manipred.features.backbones.torch_common import resize_patches

PRECISIONS = ("fp32", "bf16", "bf16-autocast")


def crops(n: int, size: int, seed: int = 0) -> np.ndarray:
    import skimage.data as skd

    rng = np.random.default_rng(seed)
    ims = [skd.chelsea(), skd.coffee(), skd.astronaut(), skd.rocket(), skd.hubble_deep_field()]
    out = []
    for i in range(n):
        im = ims[i % len(ims)]
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, -1)
        h, w = im.shape[:2]
        s = int(rng.integers(min(h, w) // 4, min(h, w)))
        y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
        out.append(im[y:y + s, x:x + s])
    return resize_patches(out, size)


def images_per_s(bb, patches: np.ndarray, runs: int, threads: int) -> dict[str, float]:
    """median and best wall-clock images/s, and images per CPU-second of this process × threads (less
    sensitive to other processes sharing the cores)."""
    bb(patches)  # warm-up (oneDNN primitive creation)
    wall, cpu = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        bb(patches)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    n = len(patches)
    return {"median": n / statistics.median(wall), "best": n / min(wall),
            "cpu": n * threads / statistics.median(cpu)}


def agreement(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    cos = (a * b).sum(1) / np.maximum(na * nb, 1e-12)
    rel = np.linalg.norm(a - b, axis=1) / np.maximum(na, 1e-12)
    return float(cos.mean()), float(cos.min()), float(rel.mean())


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), "unknown")
    flags = next((ln.split(":", 1)[1].split() for ln in out.splitlines() if ln.startswith("Flags")), [])
    isa = [f for f in flags if f.startswith("amx") or f in ("avx512_bf16", "avx512f")]
    return f"{model} (flags: {', '.join(isa) or 'no AMX/AVX-512'})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--agree-n", type=int, default=64, help="patches for the agreement figures (VGG16: half)")
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".md")))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import cv2
    cv2.setNumThreads(args.threads)
    t_start = time.time()
    load0 = os.getloadavg()

    speed: dict[str, dict[str, dict[str, float]]] = {}
    agree: dict[str, dict[str, tuple[float, float, float]]] = {}
    batch = crops(args.batch, 224, seed=0)
    for name, agree_pretrained, n_agree in (("efficientnet_lite0", True, args.agree_n),
                                            ("vgg16", False, max(args.agree_n // 2, 8))):
        speed[name] = {}
        for prec in PRECISIONS:
            bb = registry.build("backbone", {"name": name, "pretrained": False, "precision": prec,
                                             "batch_size": args.batch})
            speed[name][prec] = sp = images_per_s(bb, batch, args.runs, args.threads)
            print(f"{name:18s} {prec:14s} median {sp['median']:7.1f} best {sp['best']:7.1f} "
                  f"cpu-normalised {sp['cpu']:7.1f} img/s", flush=True)
            del bb
        pats = crops(n_agree, 224, seed=1)
        feats = {}
        for prec in PRECISIONS:
            bb = registry.build("backbone", {"name": name, "pretrained": agree_pretrained, "precision": prec,
                                             "batch_size": args.batch})
            feats[prec] = bb(pats)
            del bb
        agree[name] = {p: agreement(feats["fp32"], feats[p]) for p in PRECISIONS[1:]}
        for p, (c, cmin, r) in agree[name].items():
            print(f"{name:18s} {p:14s} cos mean {c:.5f} min {cmin:.5f} relL2 {r:.4f}", flush=True)

    hog = registry.build("backbone", "hog")
    hp = crops(512, hog.input_size, seed=2)
    hog_speed = images_per_s(hog, hp, args.runs, 1)['median']
    print(f"hog {hog_speed:.0f} patches/s", flush=True)
    hog_224 = registry.build("backbone", {"name": "hog", "input_size": 224})  # the paper's patch size, 26244-d
    hp224 = crops(128, 224, seed=3)
    hog224_speed = images_per_s(hog_224, hp224, args.runs, 1)['median']
    print(f"hog224 {hog224_speed:.0f} patches/s", flush=True)
    elapsed = time.time() - t_start
    load1 = os.getloadavg()[0]

    cmd = "python " + " ".join([Path(sys.argv[0]).as_posix(), *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "# Backbone precision: fp32 vs bf16 on CPU",
        "",
        f"- command: `{cmd.strip()}` (threads {args.threads}, batch {args.batch}, median of {args.runs} runs after 1 warm-up)",
        f"- machine: {cpu_model()}; {os.cpu_count()} logical CPUs visible; load average at start "
        f"{load0[0]:.2f}, at end {load1:.2f} (the cores are shared with other jobs: wall figures are noisy)",
        f"- torch {torch.__version__}, python {platform.python_version()}, date {dt.datetime.now().strftime('%Y-%m-%d %H:%M')}, "
        f"benchmark runtime {elapsed:.0f} s",
        "- speed: images/s through the backbone's `__call__` (uint8 → normalise → channels_last forward → float32 "
        "features), random init (weights do not change the cost)",
        "- precision: `fp32`; `bf16` = model and input cast to bfloat16 (the backbones' bf16 path); "
        "`bf16-autocast` = fp32 model under `torch.autocast('cpu', dtype=torch.bfloat16)`",
        "",
        "## Speed (images/s; in brackets the ratio vs fp32 of the same run and column)",
        "",
        *([f"**Warning:** the load average ({load0[0]:.1f} → {load1:.1f}) exceeded the {args.threads} threads used: "
           "the cores were oversubscribed by other jobs, which compresses the bf16/fp32 ratios (AMX work waits "
           "like everything else). Rerun on quiet cores for representative speed-ups.", ""]
          if max(load0[0], load1) > args.threads + 0.5 else []),
        "median / best = wall clock over the timed runs; cpu-norm = images per CPU-second of this process × "
        "threads, a rough estimate of the wall figure on otherwise idle cores. EfficientNet-Lite0 runs with "
        "its 49 BatchNorms folded into the convs (all precisions; see `torch_common.fold_batchnorm`).",
        "",
        "| backbone | precision | median | best | cpu-norm |",
        "|---|---|---|---|---|",
    ]
    for name, s in speed.items():
        for p in PRECISIONS:
            cells = []
            for col in ("median", "best", "cpu"):
                v, r = s[p][col], s[p][col] / s["fp32"][col]
                cells.append(f"{v:.1f}" if p == "fp32" else f"{v:.1f} ({r:.2f}×)")
            lines.append(f"| {name} | {p} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Feature agreement vs fp32",
        "",
        "Real-looking patches: random square crops (¼ to full short side) of skimage chelsea, coffee, astronaut, "
        "rocket, hubble_deep_field, resized bilinear to 224. relL2 = mean of ||f_bf16 − f_fp32|| / ||f_fp32||.",
        "",
        "| backbone (weights, patches) | mode | mean cosine | min cosine | mean relL2 |",
        "|---|---|---|---|---|",
    ]
    for name, a in agree.items():
        label = ("efficientnet_lite0 (shipped ImageNet weights" if name == "efficientnet_lite0"
                 else "vgg16 fc7 (random init: no VGG weights offline")
        n = args.agree_n if name == "efficientnet_lite0" else max(args.agree_n // 2, 8)
        for p, (c, cmin, r) in a.items():
            lines.append(f"| {label}, {n}) | {p} | {c:.5f} | {cmin:.5f} | {r:.4f} |")
    lines += [
        "",
        "## HOG (OpenCV, grey patch, one patch at a time)",
        "",
        f"- default (64×64 window, block 16, stride 8, cell 8, 9 bins → {hog.feature_dim}-d): "
        f"**{hog_speed:.0f} patches/s** (512 patches, cv2.setNumThreads(threads))",
        f"- input_size 224, same block/cell geometry ({hog_224.feature_dim}-d): {hog224_speed:.0f} patches/s",
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out} ({elapsed:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
