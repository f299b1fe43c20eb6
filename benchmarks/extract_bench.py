"""Feature extraction throughput: ``manipred.features.cache.extract`` end to end vs the bare backbone forward.

    nice -n 10 python benchmarks/extract_bench.py [--repeats 3] [--out benchmarks/extract_speed.md] [--json FILE]

What is measured, all in one process, on the synth ``quickstart`` set (60 clips, 160×120, ~3000 frames)
generated into a temp folder by this run:

* **synth**: ``synth.generate("quickstart", tmp)`` (default 2 worker processes, and ``workers=1``) frames/s, vs a
  bare ``cv2.VideoWriter`` (mp4v, same size and fps) writing the same number of frames from one constant image
  into the same number of files (single process).
* **extract (cold cache)**: ``extract(ds, "camshift", backbone, CropConfig(), fresh cache dir, "float32",
  num_workers)`` for num_workers 0 and 1 — decode + camshift + crop + backbone + atomic ``.npy`` writes, and the
  backbone's construction (it is built inside ``extract``) — vs the **bare forward**: the same backbone's
  ``__call__`` (uint8 → normalise → forward → float32) on the same patches (precomputed once with the same
  ``_PatchSequences`` the extractor uses), one call per sequence, so the same batches of ``batch_size``.
  Backbones: hog (all clips), efficientnet_lite0 and vgg16 (``pretrained: false``: weights do not change the
  cost) in fp32 and bf16 on a subset of clips spread over the subjects (CNNs at a few images/s on 2 shared
  cores would take many minutes on the full set).
  Ratio = extract throughput / bare throughput (goal ≥ 0.8). Reported with and without the backbone build
  time (measured separately, same run), since that is a fixed cost that a larger set amortises.
* **extract (warm cache)**: the same call again on the filled cache: backbone forwards (goal 0) and wall time,
  vs a bare ``np.load`` of every cached file.

Every figure is the median of ``--repeats`` runs, the measured variants interleaved in each repeat so load
drift hits all of them alike. The machine's 2 cores are shared: run it under ``nice -n 10``; the load average is
recorded per row. The report replaces the section between the ``extract_bench`` markers of ``--out``.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch / OpenCV load libgomp

import argparse
import datetime as dt
import json
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from manipred.core import registry
from manipred.data import synth
from manipred.features.cache import CropConfig, _PatchSequences, extract
from manipred.data.manifest import load_dataset

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- extract_bench:begin -->", "<!-- extract_bench:end -->"

# (label, backbone spec, clips: None = all, else that many spread over the subjects)
CONFIGS = [
    ("hog", {"name": "hog"}, None),
    ("efficientnet_lite0 fp32", {"name": "efficientnet_lite0", "pretrained": False, "precision": "fp32"}, 4),
    ("efficientnet_lite0 bf16", {"name": "efficientnet_lite0", "pretrained": False, "precision": "bf16"}, 4),
    ("vgg16 fp32", {"name": "vgg16", "pretrained": False, "precision": "fp32"}, 1),
    ("vgg16 bf16", {"name": "vgg16", "pretrained": False, "precision": "bf16"}, 2),
]


def load() -> float:
    return os.getloadavg()[0]


def machine() -> dict:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = re.search(r"Model name:\s*(.+)", out).group(1).strip()
    except Exception:  # noqa: BLE001
        model = platform.processor() or platform.machine()
    return {"cpu": model, "cpus": os.cpu_count(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "opencv": cv2.__version__, "python": platform.python_version(), "numpy": np.__version__,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"), "nice": os.nice(0),
            "date": dt.datetime.now().strftime("%Y-%m-%d %H:%M")}


def med(xs) -> float:
    return float(statistics.median(xs))


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


# ------------------------------------------------------------------------------------------------ synth
def bare_writer(out: Path, lengths: list[int], size: tuple[int, int], fps: float) -> None:
    """What synth cannot avoid: mp4v-encode the same frame count into as many files, from a constant image."""
    cv2.setNumThreads(1)
    W, H = size
    img = np.full((H, W, 3), 128, np.uint8)
    img[H // 4:H // 2, W // 4:W // 2] = (40, 90, 200)
    for i, n in enumerate(lengths):
        w = cv2.VideoWriter(str(out / f"c{i}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
        for _ in range(n):
            w.write(img)
        w.release()


def bench_synth(tmp: Path, repeats: int) -> tuple[Path, dict]:
    cfg = synth.resolve("quickstart")
    specs = synth.plan("quickstart")
    lengths = [s.n_frames for s in specs]
    frames = sum(lengths)
    rows = {"w2": [], "w1": [], "bare": []}
    loads = []
    keep = None
    for r in range(repeats):
        for key in ("w2", "w1", "bare"):
            d = tmp / f"synth-{key}-{r}"
            d.mkdir()
            if key == "bare":
                t, _ = timed(lambda: bare_writer(d, lengths, (cfg["width"], cfg["height"]), cfg["fps"]))
            else:
                workers = 2 if key == "w2" else 1
                t, _ = timed(lambda: synth.generate("quickstart", d, progress=False, workers=workers))
            rows[key].append(t)
            loads.append(load())
            if key == "w2" and keep is None:
                keep = d  # the dataset the extraction benchmark uses
            elif key != "w2" or r > 0:
                shutil.rmtree(d)
        print(f"synth repeat {r}: " + ", ".join(f"{k} {v[-1]:.1f}s" for k, v in rows.items()), flush=True)
    res = {"clips": len(lengths), "frames": frames, "size": f"{cfg['width']}×{cfg['height']}",
           "s": {k: med(v) for k, v in rows.items()}, "runs": rows, "load": [min(loads), max(loads)]}
    res["fps"] = {k: frames / v for k, v in res["s"].items()}
    return keep, res


# ------------------------------------------------------------------------------------------------ extract
def subset(root: Path, n: int | None):
    ds = load_dataset(root)
    if n is not None and n < len(ds.records):
        by_subj: dict[str, list] = {}
        for rec in ds.records:
            by_subj.setdefault(rec.subject, []).append(rec)
        picked, i = [], 0
        groups = list(by_subj.values())
        while len(picked) < n:  # round robin over subjects, so every subject's look is in the sample
            g = groups[i % len(groups)]
            if g:
                picked.append(g.pop(0))
            i += 1
        ds.records = picked
    return ds


def patches_of(ds, size: int) -> list[np.ndarray]:
    seqs = _PatchSequences(ds.records, "camshift", CropConfig(), size)
    return [seqs[i][1] for i in range(len(seqs))]


def bench_extract(root: Path, tmp: Path, repeats: int, configs) -> list[dict]:
    results = []
    patch_cache: dict = {}
    for label, spec, n in configs:
        ds = subset(root, n)
        frames = sum(r.n_frames for r in ds.records)
        t_build, backbone = timed(lambda: registry.build("backbone", spec))
        key = (n, backbone.input_size)
        if key not in patch_cache:
            patch_cache[key] = patches_of(ds, backbone.input_size)
        patches = patch_cache[key]
        assert sum(len(p) for p in patches) == frames
        for p in patches[:1]:  # warm-up: oneDNN primitive creation, first-touch allocations
            backbone(p[:min(len(p), getattr(backbone, "batch_size", 32))])
        runs = {"bare": [], "build": [t_build], "front": [], "nw0": [], "nw1": [], "warm": [], "warm_load": []}
        forwards = {"nw0": [], "nw1": [], "warm": []}
        loads = []
        for r in range(repeats):
            t, _ = timed(lambda: [backbone(p) for p in patches])
            runs["bare"].append(t)
            if r > 0:
                runs["build"].append(timed(lambda: registry.build("backbone", spec))[0])
            runs["front"].append(timed(lambda: patches_of(ds, backbone.input_size))[0])
            for nw in (0, 1):
                cache = tmp / f"cache-{label.replace(' ', '_')}-{r}-{nw}"
                t, ex = timed(lambda: extract(ds, "camshift", spec, CropConfig(), cache, "float32", nw, progress=False))
                runs[f"nw{nw}"].append(t)
                forwards[f"nw{nw}"].append(ex.forwards)
                assert ex.computed == len(ds.records) and ex.forwards == frames, (ex.computed, ex.forwards)
                if nw == 0:
                    t, wx = timed(lambda: extract(ds, "camshift", spec, CropConfig(), cache, "float32", 0,
                                                  progress=False))
                    runs["warm"].append(t)
                    forwards["warm"].append(wx.forwards)
                    paths = list(wx.paths.values())
                    runs["warm_load"].append(timed(lambda: [np.load(p) for p in paths])[0])
                shutil.rmtree(cache)
            loads.append(load())
            print(f"{label} repeat {r}: bare {runs['bare'][-1]:.2f}s, extract nw0 {runs['nw0'][-1]:.2f}s, "
                  f"nw1 {runs['nw1'][-1]:.2f}s, warm {runs['warm'][-1]:.3f}s (load {loads[-1]:.2f})", flush=True)
        res = {"label": label, "spec": spec, "clips": len(ds.records), "frames": frames,
               "s": {k: med(v) for k, v in runs.items()}, "runs": runs, "forwards": forwards,
               "load": [min(loads), max(loads)],
               "batch_size": getattr(backbone, "batch_size", None), "feature_dim": backbone.feature_dim}
        s = res["s"]
        res["fps"] = {"bare": frames / s["bare"], "front": frames / s["front"],
                      **{k: frames / s[k] for k in ("nw0", "nw1")},
                      **{f"{k}_nobuild": frames / max(s[k] - s["build"], 1e-9) for k in ("nw0", "nw1")}}
        res["ratio"] = {k: res["fps"][k] / res["fps"]["bare"] for k in ("nw0", "nw1", "nw0_nobuild", "nw1_nobuild")}
        # what the front end (decode + camshift + crop, same code, no backbone) allows: serial sum for nw=0
        res["ideal"] = {"nw0": s["front"] + s["bare"], "nw1": max(s["front"], s["bare"])}
        results.append(res)
        del backbone
    return results


# ------------------------------------------------------------------------------------------------ report
def report(info: dict, syn: dict, ext: list[dict], args, runtime: float, load0: float, load1: float) -> str:
    L = []
    L.append("## Feature extraction and synth (`benchmarks/extract_bench.py`)\n")
    L.append(f"- command: `nice -n 10 python benchmarks/extract_bench.py --repeats {args.repeats}` "
             f"(OMP_WAIT_POLICY={info['omp_wait_policy']}, nice {info['nice']})")
    L.append(f"- machine: {info['cpu']}, {info['cpus']} logical CPUs; torch {info['torch']} "
             f"({info['torch_threads']} threads), OpenCV {info['opencv']}, numpy {info['numpy']}, "
             f"python {info['python']}")
    L.append(f"- date {info['date']}, runtime {runtime:.0f} s; load average (1 min) at start {load0:.2f}, at end "
             f"{load1:.2f}, per row below. **The 2 cores were shared with other jobs**: "
             f"wall-clock figures are pessimistic and noisy; ratios are within one run, variants interleaved.")
    L.append(f"- every figure: median of {args.repeats} runs\n")
    s = syn
    L.append(f"### synth: `synth.generate('quickstart', tmp)` ({s['clips']} clips, {s['frames']} frames, "
             f"{s['size']})\n")
    L.append("bare = `cv2.VideoWriter` (mp4v) writing the same frames (one constant image) into as many files, "
             "one process.\n")
    L.append("| variant | seconds | frames/s | ratio vs bare writer | load |")
    L.append("|---|---:|---:|---:|---|")
    for k, name in (("bare", "bare VideoWriter"), ("w2", "synth (2 workers, the default)"), ("w1", "synth (workers=1)")):
        L.append(f"| {name} | {s['s'][k]:.2f} | {s['fps'][k]:.0f} | {s['fps'][k] / s['fps']['bare']:.3f}× | "
                 f"{s['load'][0]:.2f}–{s['load'][1]:.2f} |")
    L.append("")
    L.append("### extract, cold cache, vs the bare backbone forward on the same patches and batches\n")
    L.append("frames/s over the clips given. extract = `extract(...)` wall time, backbone build included "
             "(it happens inside); \"− build\" subtracts the median build time measured in the same run. "
             "ratio = extract frames/s ÷ bare frames/s; goal ≥ 0.8×.\n")
    L.append("| backbone | clips / frames | bare fwd f/s | build s | extract nw=0 f/s | ratio | − build | "
             "extract nw=1 f/s | ratio | − build | goal ≥ 0.8× (ratio incl. build) | load |")
    L.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|")
    for r in ext:
        f, q = r["fps"], r["ratio"]
        verdict = "; ".join(f"nw={w}: " + ("met" if q[f"nw{w}"] >= 0.8 else f"missed by {0.8 - q[f'nw{w}']:.2f}")
                            for w in (0, 1))
        L.append(f"| {r['label']} | {r['clips']} / {r['frames']} | {f['bare']:.1f} | {r['s']['build']:.2f} | "
                 f"{f['nw0']:.1f} | {q['nw0']:.2f}× | {q['nw0_nobuild']:.2f}× | {f['nw1']:.1f} | {q['nw1']:.2f}× | "
                 f"{q['nw1_nobuild']:.2f}× | {verdict} | {r['load'][0]:.2f}–{r['load'][1]:.2f} |")
    L.append("")
    L.append("Where the time goes: front end = decode + camshift + crop alone (the extractor's own "
             "`_PatchSequences`, no backbone, timed in the same run). With num_workers=0 the best extract can do "
             "is front + bare (serial); with 1 worker, max(front, bare) if the two overlapped perfectly on free "
             "cores. extract / ideal > 1 is the time lost beyond both (writes, IPC, build, contention).\n")
    L.append("| backbone | front end f/s | front s | bare fwd s | extract nw=0 s | / (front + bare) | "
             "extract nw=1 s | / max(front, bare) |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in ext:
        s_ = r["s"]
        L.append(f"| {r['label']} | {r['fps']['front']:.0f} | {s_['front']:.2f} | {s_['bare']:.2f} | {s_['nw0']:.2f} | "
                 f"{s_['nw0'] / r['ideal']['nw0']:.2f}× | {s_['nw1']:.2f} | {s_['nw1'] / r['ideal']['nw1']:.2f}× |")
    L.append("")
    L.append("### extract, warm cache (second call on the filled cache, num_workers 0)\n")
    L.append("bare = `np.load` of every cached file of the set. Goal: 0 backbone forwards.\n")
    L.append("| backbone | clips | forwards (cold → warm) | warm s | bare load s | warm / bare | warm / cold extract | goal 0 forwards |")
    L.append("|---|---:|---|---:|---:|---:|---:|---|")
    for r in ext:
        fw = max(r["forwards"]["warm"])
        L.append(f"| {r['label']} | {r['clips']} | {r['frames']} → {fw} | {r['s']['warm']:.3f} | "
                 f"{r['s']['warm_load']:.3f} | {r['s']['warm'] / max(r['s']['warm_load'], 1e-9):.2f}× | "
                 f"{r['s']['warm'] / r['s']['nw0']:.4f}× | {'met' if fw == 0 else 'MISSED'} |")
    L.append("")
    return "\n".join(L)


def splice(path: Path, section: str) -> None:
    text = path.read_text() if path.is_file() else ""
    block = f"{BEGIN}\n{section}\n{END}"
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "extract_speed.md"),
                    help="markdown file whose extract_bench section is replaced ('-' = print only)")
    ap.add_argument("--json", default=None, help="also write the raw figures here")
    ap.add_argument("--only", default=None, help="comma-separated labels (substring match) of the backbones to run")
    ap.add_argument("--no-synth-repeats", action="store_true", help="generate synth once (no synth timing repeats)")
    ap.add_argument("--render", default=None, help=argparse.SUPPRESS)  # re-render the report from a --json file
    args = ap.parse_args(argv)
    if args.render:
        d = json.loads(Path(args.render).read_text())
        section = report(d["machine"], d["synth"], d["extract"], args, d["runtime_s"], *d["load"])
        print(section)
        if args.out != "-":
            splice(Path(args.out), section)
        return 0
    t0, load0 = time.perf_counter(), load()
    info = machine()
    configs = [c for c in CONFIGS if not args.only or any(o in c[0] for o in args.only.split(","))]
    with tempfile.TemporaryDirectory(prefix="manipred_extract_bench_") as d:
        tmp = Path(d)
        root, syn = bench_synth(tmp, 1 if args.no_synth_repeats else args.repeats)
        ext = bench_extract(root, tmp, args.repeats, configs)
    runtime, load1 = time.perf_counter() - t0, load()
    section = report(info, syn, ext, args, runtime, load0, load1)
    print(section)
    if args.out != "-":
        splice(Path(args.out), section)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "synth": syn, "extract": ext,
                                               "load": [load0, load1], "runtime_s": runtime}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
