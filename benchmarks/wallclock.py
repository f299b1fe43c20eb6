"""Wall-clock checks moved out of the test suite (timings are flaky on shared cores; run by hand).

    nice -n 10 python benchmarks/wallclock.py [--quickstart]

Prints each measurement beside its target and exits 1 when one misses it:
  * crop_patch, 224-px patch from 640×480: target < 2 ms per patch (about 1 ms typical);
  * CamShift step: targets < 2 ms at 320×240 and < 5 ms at 640×480 (2× slack allowed, as the old tests);
  * --quickstart: `manipred fit --config configs/quickstart.yaml` from an empty folder, target < 300 s
    (3 min on a quiet 2-core machine), run in a temporary directory.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from manipred.features.tracking.camshift import CamShiftTracker  # noqa: E402
from manipred.features.tracking.crop import crop_patch  # noqa: E402
from tests.test_tracking import synthetic  # noqa: E402


def crop_ms() -> float:
    img = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    t = time.perf_counter()
    for i in range(200):
        crop_patch(img, (300 + i, 200, 400 + i, 300), 224, 224)
    return (time.perf_counter() - t) / 200 * 1e3


def camshift_ms(frames) -> float:
    tr = CamShiftTracker()
    tr.step(frames[0])
    t = time.perf_counter()
    for f in frames[1:]:
        tr.step(f)
    return (time.perf_counter() - t) / (len(frames) - 1) * 1e3


def quickstart_s() -> float:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config", str(REPO / "configs" / "quickstart.yaml")],
                       cwd=d, check=True, capture_output=True)
        return time.perf_counter() - t


def main() -> int:
    frames, _ = synthetic(T=40, W=640, H=480)
    small = [cv2.resize(f, (320, 240)) for f in frames]
    checks = [("crop_patch 224 px (ms)", crop_ms(), 2.0),
              ("camshift 320x240 (ms/frame)", camshift_ms(small), 2 * 2.0),
              ("camshift 640x480 (ms/frame)", camshift_ms(frames), 2 * 5.0)]
    if "--quickstart" in sys.argv:
        checks.append(("quickstart fit, cold (s)", quickstart_s(), 300.0))
    ok = True
    for name, value, limit in checks:
        ok &= value < limit
        print(f"{name:32s} {value:8.2f}  (target < {limit:g}){'' if value < limit else '  MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
