"""The README's main job, exactly as configured (only its output folders moved into tmp), run as a new
user runs it: a fresh process on a non-terminal, W&B at its default (offline)."""
import json
import os
import re
import subprocess
import sys

import pytest

from tests.conftest import REPO


def fit(cwd, run_dir):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("WANDB_", "MANIPRED_WANDB"))}
    # the README's figures are from 2 compute threads (the 2-core machine); another thread count sums in another
    # order and trains to other figures (1 thread: acc_frame 0.326, not 0.367), so pin it, also under pytest -n
    env.update(OMP_NUM_THREADS="2", MKL_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config",
                          str(REPO / "configs" / "quickstart.yaml"), f"--trainer.default_root_dir={run_dir}"],
                         cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:]
    return out.stdout.strip().splitlines(), json.loads((cwd / run_dir / "metrics.json").read_text())


@pytest.mark.slow
def test_quickstart_agrees_with_the_readme(tmp_path):
    """The first run (cold cache: data rendered, features extracted) gives the figures the README quotes.
    That a warm cache (a rerun) gives identical metrics is checked on tiny data in
    ``test_determinism.py::test_cold_warm_and_workers_give_identical_metrics``, which fails when the dedicated
    generators are dropped (this test, when it also ran the warm rerun, failed on the same break with cold
    0.396/0.467, warm 0.411/0.400 -- the reported defect). The first run prints at most 15 lines, the result line last; broken
    once by going back to Lightning's WandbLogger (43 lines). Wall time is measured in benchmarks/wallclock.py,
    not asserted here."""
    lines, cold = fit(tmp_path, "runs/quickstart")
    assert len(lines) <= 15, lines
    assert lines[-1].startswith("acc_frame=") and lines[-1].endswith("runs/quickstart/metrics.json")
    assert list((tmp_path / ".cache" / "manipred").glob("*/*.npy")), "the first run fills the feature cache"
    assert cold["chance"] == pytest.approx(0.2)
    assert (tmp_path / "runs" / "quickstart" / "plots" / "acc_curves.png").stat().st_size > 10_000
    quoted = re.search(r"scores `acc_frame=([\d.]+) acc_video=([\d.]+) \(chance 0\.200\)`",
                       " ".join((REPO / "README.md").read_text().split()))
    assert quoted, "README: the quickstart's figure line moved"
    # The README's figures are from the CPU it names; another CPU's vector width sums floats in another order and
    # trains to other figures (measured: Intel Xeon AVX-512 0.367 / 0.400, AMD EPYC AVX2 0.436 / 0.333), so the
    # check is a band: 0.1 per frame, 2 of the 15 held-out clips per video; a pipeline at chance (0.2) fails it
    frame, video = (float(q) for q in quoted.groups())
    assert abs(cold["acc_frame"] - frame) <= 0.1, (cold["acc_frame"], frame)
    assert abs(cold["acc_video"] - video) <= 2 / 15 + 1e-9, (cold["acc_video"], video)
