"""How fast the annotation page steps through tests/data/box.mp4 (640x480, 455 frames), in headless Chromium.

Measures, on a fresh dataset root holding the clip:
  server   decoding + JPEG-encoding the whole clip into ROOT/.annotate/frames (frames/s, MB on disk), and the
           latency of one frame request once cached (urllib, 455 requests)
  page     step-to-paint time (the page's own ``performance.now()`` from the step to the painted canvas) for
           100 single steps (Right, one at a time), 100 steps sent as fast as a held key (no waiting), and
           jumps (End; 40 random slider positions), with the frame cache cold (server just started, nothing
           decoded: decoding runs while you step) and warm (a restarted server finds the frames on disk)
Also the JPEG size per frame at other qualities. Run by hand: ``PYTHONPATH=. nice -n 10 python
benchmarks/annotate_stepping.py [--out benchmarks/annotate_stepping.md]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import random
import shutil
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from manipred.apps.annotate.server import make_server  # noqa: E402
from manipred.data.video import iter_frames  # noqa: E402
from manipred.apps.webpage.serve import background  # noqa: E402
from tests.browser import Browser  # noqa: E402

CLIP = REPO / "tests" / "data" / "box.mp4"
N = 455


def make_root(root: Path) -> Path:
    (root / "videos").mkdir(parents=True)
    os.symlink(CLIP, root / "videos" / "box.mp4")
    (root / "dataset.json").write_text(json.dumps({"schema": 1, "name": "bench", "actions": {"box": ["push", "lift"]}}))
    (root / "manifest.csv").write_text("seq_id,subject,object,action,n_frames,touch_frame,video\n"
                                       f"box,s1,box,,{N},,videos/box.mp4\n")
    return root


def q(xs: list[float]) -> str:
    xs = sorted(xs)
    p95 = xs[min(len(xs) - 1, int(round(0.95 * (len(xs) - 1))))]
    return f"median {statistics.median(xs):.1f}, p95 {p95:.1f}, max {xs[-1]:.1f} (n={len(xs)})"


def page_run(root: Path, profile: Path) -> dict:
    srv = background(make_server(root, 0, quiet=True))
    base = f"http://127.0.0.1:{srv.server_port}/"
    out = {}
    try:
        with Browser(profile) as b:
            t0 = time.perf_counter()
            b.goto(base + "index.html")
            b.wait_for("document.body.dataset.shown === 'box#0'", poll=0.005)
            out["open_to_first_frame_ms"] = 1000 * (time.perf_counter() - t0)

            def steps(n, wait):
                k0 = len(b.eval("annotator.stepTimes"))
                start = b.eval("annotator.frame")
                for i in range(n):
                    b.key("ArrowRight", keycode=39)
                    if wait:
                        b.wait_for(f"document.body.dataset.shown === 'box#{start + i + 1}'", poll=0.002)
                b.wait_for(f"document.body.dataset.shown === 'box#{start + n}'", poll=0.002)
                return b.eval("annotator.stepTimes")[k0:]

            out["single_steps_ms"] = steps(100, wait=True)
            out["held_key_ms"] = steps(100, wait=False)
            k0 = len(b.eval("annotator.stepTimes"))
            b.key("End", keycode=35)
            b.wait_for(f"document.body.dataset.shown === 'box#{N - 1}'", poll=0.002)
            out["jump_to_end_ms"] = b.eval("annotator.stepTimes")[k0:]
            rng = random.Random(0)
            jumps = []
            for _ in range(40):
                t = rng.randrange(N)
                k0 = len(b.eval("annotator.stepTimes"))
                b.eval(f"(() => {{ const s = document.getElementById('scrub'); s.value = '{t}'; "
                       f"s.dispatchEvent(new Event('input')); }})()")
                b.wait_for(f"document.body.dataset.shown === 'box#{t}'", poll=0.002)
                jumps += b.eval("annotator.stepTimes")[k0:][-1:]
            out["random_jumps_ms"] = jumps
    finally:
        srv.shutdown()
        srv.server_close()
        srv.api.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="annotate-bench-"))
    lines = []
    try:
        # server: cold decode of the whole clip, then cached requests
        root = make_root(tmp / "server")
        srv = background(make_server(root, 0, quiet=True))
        base = f"http://127.0.0.1:{srv.server_port}/"
        t0 = time.perf_counter()
        urllib.request.urlopen(base + "api/clip?seq=box").read()
        first = time.perf_counter() - t0
        urllib.request.urlopen(base + f"api/frame?seq=box&t={N - 1}").read()
        full = time.perf_counter() - t0
        lat = []
        for t in range(N):
            t1 = time.perf_counter()
            urllib.request.urlopen(base + f"api/frame?seq=box&t={t}").read()
            lat.append(1000 * (time.perf_counter() - t1))
        srv.shutdown()
        srv.server_close()
        srv.api.close()
        folder = next((root / ".annotate" / "frames").iterdir())
        mb = sum(p.stat().st_size for p in folder.glob("*.jpg")) / 1e6
        lines += ["## Server (quality 90, the default)", "",
                  f"- first frame ready (api/clip, decoding starts): {1000 * first:.0f} ms",
                  f"- whole clip decoded + encoded: {full:.2f} s = {N / full:.0f} frames/s",
                  f"- cache on disk: {mb:.1f} MB for {N} frames ({1000 * mb / N:.0f} kB/frame)",
                  f"- one cached frame over HTTP (urllib): {q(lat)} ms", ""]
        frames = [f for _, f in zip(range(60), iter_frames(CLIP))]
        sizes = {qq: np.mean([len(cv2.imencode('.jpg', f, [cv2.IMWRITE_JPEG_QUALITY, qq])[1]) for f in frames]) / 1e3
                 for qq in (75, 80, 85, 90, 95)}
        lines += ["JPEG kB/frame by quality (first 60 frames): " +
                  ", ".join(f"{k}: {v:.0f}" for k, v in sizes.items()), ""]
        # page: cold, then warm (restarted server, same root)
        root = make_root(tmp / "page")
        for label in ("cold cache (nothing decoded when the page opens)", "warm cache (server restarted)"):
            (root / ".annotate" / "state.json").unlink(missing_ok=True)  # start at frame 0 (not resume) each time
            r = page_run(root, tmp / f"profile-{label[:4]}")
            lines += [f"## Page, {label}", "",
                      f"- open to first frame painted: {r['open_to_first_frame_ms']:.0f} ms (includes page load)",
                      f"- single steps (Right, waiting for each paint): {q(r['single_steps_ms'])} ms",
                      f"- held key (100 Right presses without waiting): {q(r['held_key_ms'])} ms",
                      f"- jump to the last frame (End): {r['jump_to_end_ms'][-1]:.0f} ms",
                      f"- 40 random slider jumps: {q(r['random_jumps_ms'])} ms", ""]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()
    head = ["# Annotation page: stepping through tests/data/box.mp4", "",
            f"- command: `PYTHONPATH=. nice -n 10 python benchmarks/annotate_stepping.py --out {a.out}`",
            f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs (shared); "
            f"load average {load0[0]:.1f} at start, {load1[0]:.1f} at end; OpenCV {cv2.__version__}, "
            f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M')}",
            "- times are the page's own `performance.now()` from the step (key handler) to the painted canvas", ""]
    text = "\n".join(head + lines)
    print(text)
    if a.out:
        Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
