"""Streaming cost per frame of an encoder's ``step`` on HOG-sized features (1764-d), one sequence, one thread.

Usage: python benchmarks/minirocket_step.py [--frames 300] [--length 300] [--threads 1]
The encoders are fitted (``fit_data``) on random 1764-d series of ``--length`` frames: the ring of minirocket
is 8 * max dilation + 1 frames, its dilations come from that length. Prints one line per encoder.
"""
from __future__ import annotations

import argparse
import time

import torch

from manipred.models.network import ManipulationNet


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--length", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    for enc in ({"name": "minirocket"}, {"name": "tcn", "proj": 64, "hidden": 64, "levels": 4},
                {"name": "lstm", "proj": 64, "hidden": 64}):
        net = ManipulationNet(1764, 5, 4, enc, {"action": "action"}).eval()
        net.fit_data([torch.rand(a.length, 1764) for _ in range(4)])
        x = torch.rand(a.frames, 1, 1764)
        with torch.inference_mode():
            state = net.initial_state(1)
            for t in range(20):
                _, state = net.step(x[t], state)
            start = time.perf_counter()
            for t in range(a.frames):
                _, state = net.step(x[t], state)
            ms = (time.perf_counter() - start) / a.frames * 1e3
        print(f"{enc['name']:<11} {ms:.3f} ms/frame (net.step: normalisation + encoder + action head)")


if __name__ == "__main__":
    main()
