"""Fit / per-frame prediction time of the SVM and GMM-HMM baselines on MAD-sized cached features.

MAD-sized: 5 objects × 5 actions = 25 classes, 25 training sequences per class (625 in all, as many as
the whole MAD dataset), ~100 frames each (uniform in [80, 120]), 4096-d features (VGG fc-sized; use
``--dim 1764`` for HOG-sized). One model is fitted over all 25 classes; every sequence's ``allowed`` mask
is its object's 5 actions, and held-out accuracy is the per-object 5-way accuracy (chance 20%).

Features are random but structured: each class has a smooth latent trajectory (piecewise-linear through
4 random key points in a 32-d latent space; the 5 actions of an object are the object's key points plus
``spread`` × noise, so they are hard to tell apart), per-sequence speed/offset jitter, per-frame latent
noise (``jitter``), projected to D dims by a fixed random matrix, plus Gaussian noise, through a ReLU
(non-negative like CNN features), float32.

    python benchmarks/baseline_fit_time.py                  # writes benchmarks/baseline_fit_time.md
    python benchmarks/baseline_fit_time.py --quick          # small smoke run, prints only
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from manipred.models.baselines import HMMBaseline, SVMBaseline

N_OBJ, N_ACT, LAT = 5, 5, 32


def make_split(n_per_class: int, dim: int, seed: int, noise: float, tmin: int, tmax: int,
               spread: float = 0.25, jitter: float = 1.0):
    rng = np.random.default_rng(2024)  # class structure, shared by every split
    proj = (rng.standard_normal((LAT, dim)) / np.sqrt(LAT)).astype(np.float32)
    obj_keys = rng.standard_normal((N_OBJ, 4, LAT))
    keys = obj_keys[:, None] + spread * rng.standard_normal((N_OBJ, N_ACT, 4, LAT))
    rng = np.random.default_rng(seed)
    seqs, ys, allowed = [], [], []
    for o in range(N_OBJ):
        mask = np.zeros(N_OBJ * N_ACT, bool)
        mask[o * N_ACT:(o + 1) * N_ACT] = True
        for a in range(N_ACT):
            for _ in range(n_per_class):
                T = int(rng.integers(tmin, tmax + 1))
                start = rng.uniform(0, 0.3)
                u = np.clip(3.0 * np.linspace(start / 3.0, 1.0, T) ** rng.uniform(0.7, 1.4), 0, 2.999)
                i = u.astype(int)
                f = (u - i)[:, None]
                k = keys[o, a]
                z = k[i] * (1 - f) + k[i + 1] * f + jitter * rng.standard_normal((T, LAT))
                x = z.astype(np.float32) @ proj
                x += noise * rng.standard_normal((T, dim), dtype=np.float32)
                np.maximum(x, 0, out=x)
                seqs.append(x)
                ys.append(o * N_ACT + a)
                allowed.append(mask)
    return seqs, np.array(ys), allowed


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run(model, train, test):
    (tr, ytr, atr), (te, yte, ate) = train, test
    t0 = time.perf_counter()
    model.fit(tr, ytr, N_OBJ * N_ACT, allowed=atr)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    outs = [model.predict_frames(s, a) for s, a in zip(te, ate)]
    pred_s = time.perf_counter() - t0
    frames = sum(len(s) for s in te)
    acc_last = float(np.mean([o[-1].argmax() == y for o, y in zip(outs, yte)]))
    acc_frames = float(np.mean(np.concatenate([o.argmax(1) == y for o, y in zip(outs, yte)])))
    acc_30 = float(np.mean([o[min(29, len(o) - 1)].argmax() == y for o, y in zip(outs, yte)]))
    return {"fit_s": fit_s, "pred_ms_per_frame": 1e3 * pred_s / frames, "acc_seq": acc_last,
            "acc_frame": acc_frames, "acc_at30": acc_30}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=25, help="training sequences per class (25 -> 625)")
    ap.add_argument("--test-per-class", type=int, default=5)
    ap.add_argument("--dim", type=int, default=4096)
    ap.add_argument("--noise", type=float, default=4.0, help="per-dimension Gaussian feature noise")
    ap.add_argument("--spread", type=float, default=0.25, help="how far an object's actions differ")
    ap.add_argument("--jitter", type=float, default=1.0, help="per-frame latent noise")
    ap.add_argument("--quick", action="store_true", help="small smoke run, no markdown")
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".md")))
    args = ap.parse_args(argv)
    if args.quick:
        args.per_class, args.test_per_class, args.dim = 4, 2, 512
    t0 = time.perf_counter()
    train = make_split(args.per_class, args.dim, 1, args.noise, 80, 120, args.spread, args.jitter)
    test = make_split(args.test_per_class, args.dim, 2, args.noise, 80, 120, args.spread, args.jitter)
    gen_s = time.perf_counter() - t0
    n_frames = sum(len(s) for s in train[0])
    print(f"data: {len(train[0])} train seqs, {n_frames} frames × {args.dim} (float32, "
          f"{n_frames * args.dim * 4 / 2**30:.2f} GiB), {len(test[0])} test seqs; generated in {gen_s:.1f}s",
          flush=True)
    configs = [("svm", "defaults (window 36, stride 4, meanstd, rbf C=1, majority)", SVMBaseline()),
               ("svm", "calibrate=True", SVMBaseline(calibrate=True)),
               ("hmm", "defaults (5 states, n_mix 2, diag, n_iter 20)", HMMBaseline()),
               ("hmm", "n_mix=1", HMMBaseline(n_mix=1))]
    rows = []
    for name, label, model in configs:
        r = run(model, train, test)
        rows.append((name, label, r))
        print(f"{name:4s} {label:55s} fit {r['fit_s']:7.1f}s  predict {r['pred_ms_per_frame']:.3f} ms/frame  "
              f"acc(seq) {r['acc_seq']:.2f}  acc(frame) {r['acc_frame']:.2f}  acc@30 {r['acc_at30']:.2f}",
              flush=True)
    if args.quick:
        return 0
    import sklearn
    import hmmlearn
    cmd = "python benchmarks/baseline_fit_time.py" + "".join(f" {a}" for a in (argv or sys.argv[1:]))
    lines = [
        "# Baseline fit / prediction time (MAD-sized synthetic features)", "",
        f"Command: `{cmd}`  ", f"Date: {time.strftime('%Y-%m-%d %H:%M')}", "",
        f"Machine: {_cpu_model()}, {os.cpu_count()} CPU cores visible, shared with other jobs (load average "
        f"at the end {os.getloadavg()[0]:.1f}: times are upper bounds); Python {platform.python_version()}, numpy {np.__version__}, "
        f"scikit-learn {sklearn.__version__}, hmmlearn {hmmlearn.__version__}.", "",
        f"Data: {len(train[0])} training sequences (25 classes = 5 objects × 5 actions, {args.per_class} per "
        f"class), {n_frames} frames (80–120 per sequence) × {args.dim}-d float32; one model over all 25 "
        f"classes, `allowed` = the object's 5 actions (5-way, chance 0.20); {len(test[0])} held-out "
        f"sequences (noise {args.noise}, spread {args.spread}, jitter {args.jitter}). PCA to 128 fitted on a 20000-frame subsample of the training frames (the default).",
        "", "| baseline | config | fit (s) | predict (ms/frame) | acc whole-seq | acc per-frame | acc @ frame 30 |",
        "|---|---|---:|---:|---:|---:|---:|"]
    for name, label, r in rows:
        lines.append(f"| {name} | {label} | {r['fit_s']:.1f} | {r['pred_ms_per_frame']:.3f} | "
                     f"{r['acc_seq']:.2f} | {r['acc_frame']:.2f} | {r['acc_at30']:.2f} |")
    lines += ["", "Prediction time is `predict_frames` over whole held-out sequences (all frames' causal "
              "outputs at once) divided by their frame count, PCA projection included. Accuracies are on "
              "synthetic data and only show the pipeline works; they say nothing about MAD."]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
