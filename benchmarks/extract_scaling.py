"""`manipred extract` on 1 process vs 2 (`--trainer.devices 2 --trainer.strategy ddp`, CPU, gloo), HOG,
measured in one run: wall seconds of each command, the ratio, and whether the caches are byte-identical.

    nice -n 10 python benchmarks/extract_scaling.py [--preset mad] [--set '{reps: 1}'] [--data DIR]

The data set is generated once into --data (default /tmp/manipred-extract-scaling/<preset>); each command
extracts into its own fresh cache folder; the 1- and 2-process runs alternate over --repeats and the median of
each is reported. Wall time includes each process's start (imports, DDP init), which a larger set amortises.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import yaml


def digest(folder: Path) -> str:
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*.npy")):
        h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="mad")
    ap.add_argument("--set", default="{}", help="preset overrides for manipred synth")
    ap.add_argument("--data", default=None)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    work = Path(a.data or f"/tmp/manipred-extract-scaling/{a.preset}")
    root = work / "data"
    if not (root / "manifest.csv").is_file():
        subprocess.run([sys.executable, "-m", "manipred.apps.cli", "synth", "--preset", a.preset, "--out", str(root),
                        "--set", a.set], check=True)
    times: dict[int, list[float]] = {1: [], 2: []}
    digests: dict[int, str] = {}
    for _ in range(a.repeats):
        for procs in (1, 2):
            cache = work / f"cache{procs}"
            shutil.rmtree(cache, ignore_errors=True)
            cfg = work / f"cfg{procs}.yaml"
            cfg.write_text(yaml.safe_dump({"data": {"dataset": {"name": "manifest", "root": str(root)},
                                                    "tracker": "camshift", "backbone": "hog",
                                                    "cache_dir": str(cache)}, "trainer": {"accelerator": "cpu"}}))
            opts = ["--trainer.devices", "2", "--trainer.strategy", "ddp"] if procs == 2 else []
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "manipred.apps.cli", "extract", "--config", str(cfg), *opts],
                           check=True, stdout=subprocess.DEVNULL)
            times[procs].append(time.perf_counter() - t0)
            digests[procs] = digest(cache)
    one, two = statistics.median(times[1]), statistics.median(times[2])
    n = sum(1 for _ in (work / "cache1").rglob("*.npy")) // 2
    print(f"| processes | sequences | wall s (median of {a.repeats}) | speed-up |")
    print("|---|---|---|---|")
    print(f"| 1 | {n} | {one:.1f} | 1.00 |")
    print(f"| 2 (ddp, gloo) | {n} | {two:.1f} | {one / two:.2f} |")
    print(f"\nbyte-identical caches: {digests[1] == digests[2]}; machine: {platform.node()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
