"""The paper's baselines through the CLI: the previous implementation vs today's, in the same run.

Previous (``--before``, reproduced in the subprocess by restoring the old calls): the SVC fitted and evaluated
through libsvm's own kernel (``SVC.fit``, ``SVC.decision_function``); the GMM-HMM's class models fitted one after
another in this process, and its emission densities computed with one hmmlearn call per class model. Today: the
SVC fitted on its BLAS-computed Gram matrix and evaluated from BLAS kernel matrices
(``manipred.models.baselines.kernel_svc``); the class models fitted side by side in worker processes (``n_jobs=-1``),
and the emission densities of all class models computed at once (``hmm.emission_loglik``). Both run the same
``manipred`` command on the same cached features, one after the other, in their own subprocesses with fresh
output folders, so each includes what a user waits for: the final fit, the 3 inner tuning fits, the decision
tuning, the test, metrics, report and figures. Reported per baseline: wall seconds of both, their ratio, peak
RSS, both runs' acc_video and the largest difference between their test probabilities (the same models, so
float noise or zero).

    python benchmarks/baseline_speed.py                      # one fold (`manipred fit`), svm_hog and hmm_hog
    python benchmarks/baseline_speed.py --crossval           # all five LOSO folds (`manipred crossval`)
    python benchmarks/baseline_speed.py --write benchmarks/baseline_speed.md   # also append the table there
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def as_before() -> None:
    """Run ``manipred`` (the remaining argv) with the baselines' previous code paths restored."""
    from manipred.models.baselines import hmm, kernel_svc

    kernel_svc.fit = lambda svc, X, y, gram_max_mb: svc.fit(X, y)
    kernel_svc.decision_function = lambda svc, X: svc.decision_function(X)
    hmm.joblib.cpu_count = lambda: 1  # one worker: Parallel(n_jobs=1) fits the classes in this process, in turn

    def emissions_one_by_one(models, Z):  # one hmmlearn call per class model (and, inside it, per state)
        out = np.full((len(Z), len(models), max(m.n_components for m in models)), -np.inf)
        for k, m in enumerate(models):
            out[:, k, :m.n_components] = m._compute_log_likelihood(Z)
        return out

    hmm.emission_loglik = emissions_one_by_one
    from manipred.apps.cli import main

    sys.argv = ["manipred", *sys.argv[2:]]
    main()


def run(cmd: list[str], log: Path) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB of the subprocess; the HMM's worker processes come on top, 0.1–0.2 GiB each)."""
    t = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise SystemExit(f"{' '.join(cmd)} failed (exit {status}), see {log}")
    return wall, usage.ru_maxrss / 1024


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--before":
        as_before()
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", nargs="+", default=["configs/baselines/svm_hog.yaml", "configs/baselines/hmm_hog.yaml"])
    ap.add_argument("--crossval", action="store_true", help="all LOSO folds (manipred crossval) instead of one fit")
    ap.add_argument("--out", default="runs/baseline_speed")
    ap.add_argument("--write", default=None, help="append the results table to this Markdown file")
    ap.add_argument("--paths", nargs="+", default=["before", "today"], choices=["before", "today"])
    a = ap.parse_args()
    from manipred.core.contract import load_predictions

    verb = "crossval" if a.crossval else "fit"
    rows = []
    for cfg in a.configs:
        res = {}
        for path in a.paths:
            out = Path(a.out) / verb / f"{Path(cfg).stem}_{path}"
            shutil.rmtree(out, ignore_errors=True)
            out.parent.mkdir(parents=True, exist_ok=True)
            where = ["--out", str(out)] if a.crossval else ["--trainer.default_root_dir", str(out)]
            head = [sys.executable, __file__, "--before"] if path == "before" else [sys.executable, "-m", "manipred.apps.cli"]
            load0 = os.getloadavg()[0]
            wall, rss = run([*head, verb, "--config", cfg, *where], Path(str(out) + ".log"))
            m = json.loads((out / "metrics.json").read_text())
            res[path] = {"wall": wall, "rss": rss, "acc_video": m["acc_video"], "out": out}
            print(f"{Path(cfg).stem} {path}: {wall:.1f} s, peak RSS {rss:.0f} MiB, acc_video {m['acc_video']:.4f}, "
                  f"load {load0:.1f}->{os.getloadavg()[0]:.1f}", flush=True)
        if len(res) < 2:
            continue
        pa = load_predictions(res["before"]["out"] / "predictions.npz")
        pb = load_predictions(res["today"]["out"] / "predictions.npz")
        diff = max(float(np.abs(x.probs - y.probs).max()) for x, y in zip(pa, pb))
        ratio = res["before"]["wall"] / res["today"]["wall"]
        print(f"{Path(cfg).stem}: ratio {ratio:.2f}x, max |probs difference| {diff:.2e}", flush=True)
        rows.append((Path(cfg).stem, res, ratio, diff))
    if a.write:
        info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
        cpu = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")),
                   platform.processor())
        flags = next((ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), [])
        isa = " ".join(f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags) or "none"
        lines = [f"\n## `python benchmarks/baseline_speed.py{' --crossval' if a.crossval else ''}` "
                 f"({datetime.date.today()}, {cpu}, {os.cpu_count()} cores, flags {isa})\n",
                 "| config | command | before (s) | today (s) | ratio | peak RSS before / today (MiB) "
                 "| acc_video before / today | max abs probs difference |",
                 "|---|---|---:|---:|---:|---:|---|---:|"]
        for name, res, ratio, diff in rows:
            b, t = res["before"], res["today"]
            lines.append(f"| {name} | {verb} | {b['wall']:.1f} | {t['wall']:.1f} | **{ratio:.2f}×** | {b['rss']:.0f} / "
                         f"{t['rss']:.0f} | {b['acc_video']:.4f} / {t['acc_video']:.4f} | {diff:.1e} |")
        with open(a.write, "a") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
