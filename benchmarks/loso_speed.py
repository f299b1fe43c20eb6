"""Leave-one-subject-out training time of several ways to run the same crossval, in one run.

Each path runs ``manipred crossval`` of one config on the same cached features, in its own subprocess, fresh
output folders, the paths interleaved round by round (``--rounds``), so each includes what a user waits for:
every fold's final model and its inner tuning models, decision tuning, test and results. A path is

    lockstep            this checkout, --lockstep true
    lightning           this checkout, --lockstep false (one Lightning fit per model)
    NAME=src:PATH       the checkout at PATH (e.g. a worktree of an earlier commit), its default engine

Reported: wall seconds per path (median over rounds), the ratio of the first path's to each (> 1: faster
than the first), peak RSS, the mean video accuracy and the largest difference of the test probabilities
against the first path.

    git worktree add /tmp/before <commit>
    nice -n 10 python benchmarks/loso_speed.py --config configs/mad_hog_lstm.yaml --epochs 30 \\
        --paths before=src:/tmp/before lockstep
    python benchmarks/loso_speed.py --paths lockstep lightning --epochs 30
    python benchmarks/loso_speed.py --recurrence 20   # one model's recurrence: the kernel vs nn.LSTM / nn.GRU
    python benchmarks/loso_speed.py --step 20         # one lockstep step of 20 models (PYTHONPATH=PATH: a checkout's)
    python benchmarks/loso_speed.py --optimizer 20    # their optimiser step: each its own against the shared one
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def command(path: str) -> tuple[list[str], dict]:
    """(arguments, environment) of a path."""
    if path in ("lockstep", "lightning"):
        return [f"--lockstep={'true' if path == 'lockstep' else 'false'}"], {"PYTHONPATH": str(REPO)}
    name, _, src = path.partition("=")
    if not src.startswith("src:"):
        raise SystemExit(f"--paths: {path!r}: expected lockstep, lightning or NAME=src:PATH")
    return [], {"PYTHONPATH": src[4:]}


def run(path: str, cfg: str, epochs: int, out: Path, extra: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of the path's crossval in a subprocess, run from the path's checkout (so
    that ``python -m`` imports that checkout's package: the working directory comes first on sys.path; link
    its ``data`` and ``.cache`` to this checkout's to share the data and the features)."""
    args, env = command(path)
    root = Path(env["PYTHONPATH"])
    out = out.absolute()
    legacy = "manipred" + ".cli"  # the entry of checkouts from before the layer folders
    entry = "manipred.apps.cli" if (root / "manipred" / "apps" / "cli.py").is_file() else legacy
    out.parent.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    with open(out.with_suffix(".log"), "w") as f:
        p = subprocess.Popen([sys.executable, "-m", entry, "crossval", "--config", cfg, "--out", str(out),
                              f"--trainer.max_epochs={epochs}", "--plots=false", *args, *extra],
                             stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "MANIPRED_WANDB": "0", **env},
                             cwd=root)
        _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise SystemExit(f"{path} failed (exit {status}), see {out.with_suffix('.log')}")
    return wall, usage.ru_maxrss / 1024


def probs(out: Path) -> list[np.ndarray]:
    sys.path.insert(0, str(REPO))
    from manipred.core.contract import load_predictions

    return [p.probs for p in sorted(load_predictions(out / "predictions.npz"), key=lambda p: p.seq_id)]


def crossval_times(a) -> None:
    walls = {p: [] for p in a.paths}
    rss = {}
    for r in range(a.rounds):
        for p in a.paths:
            out = Path(a.out) / f"r{r}" / p.partition("=")[0]
            wall, rss[p] = run(p, a.config, a.epochs, out, a.extra)
            walls[p].append(wall)
            print(f"round {r}: {p}: {wall:.1f} s", flush=True)
    first = a.paths[0]
    base = probs(Path(a.out) / "r0" / first.partition("=")[0])
    print(f"\n{a.config}, {a.epochs} epochs, {torch.get_num_threads()} threads, {a.rounds} round(s)\n")
    print("| path | wall s (median) | first ÷ this | peak RSS MiB | acc_video | max abs Δ probs vs first |")
    print("|---|---:|---:|---:|---:|---:|")
    for p in a.paths:
        out = Path(a.out) / "r0" / p.partition("=")[0]
        m = json.loads((out / "metrics.json").read_text())
        diff = max(float(np.abs(x - y).max()) for x, y in zip(base, probs(out)))
        w = float(np.median(walls[p]))
        print(f"| {p} | {w:.1f} | {np.median(walls[first]) / w:.3f} | {rss[p]:.0f} | {m['acc_video']:.3f} | {diff:.2e} |")


def recurrence_times(repeats: int, B: int = 10, T: int = 100, H: int = 64) -> None:
    """Forward + backward of one model's recurrence (batch B, T frames, hidden H): the kernel vs torch's."""
    from manipred.models import recurrence

    if recurrence.compiled() is None:
        raise SystemExit("the compiled kernel is not available here")
    print("| cell | torch ms | kernel ms | torch ÷ kernel |\n|---|---:|---:|---:|")
    for cell, G in (("lstm", 4 * H), ("gru", 3 * H)):
        rnn = (torch.nn.LSTM if cell == "lstm" else torch.nn.GRU)(G, H, batch_first=True)
        x = torch.randn(B, T, G, requires_grad=True)
        gi = torch.randn(1, B, T, G, requires_grad=True)
        w, b = rnn.weight_hh_l0.detach()[None].requires_grad_(True), rnn.bias_hh_l0.detach()[None].requires_grad_(True)

        def torch_step():
            rnn(x)[0].sum().backward()

        def kernel_step():
            (recurrence.lstm(gi, w) if cell == "lstm" else recurrence.gru(gi, w, b)).sum().backward()

        t_torch, t_kernel = [], []
        for _ in range(repeats):
            for fn, acc in ((torch_step, t_torch), (kernel_step, t_kernel)):
                t = time.perf_counter()
                fn()
                acc.append(time.perf_counter() - t)
        a, k = np.median(t_torch) * 1e3, np.median(t_kernel) * 1e3
        print(f"| {cell} | {a:.2f} | {k:.2f} | {a / k:.2f} |")


def step_times(n_models: int, repeats: int = 10, B: int = 10, D: int = 1764) -> None:
    """One lockstep step (stacked forward + backward, input normalisation folded in) of ``n_models`` LSTM
    encoders (proj 64, hidden 64) on random rows shaped like SynthMAD's HOG batches; run it from two checkouts
    (``PYTHONPATH=PATH``) to compare their engines."""
    from manipred.models.encoders import LSTMEncoder

    torch.manual_seed(0)
    encs = [LSTMEncoder(D, hidden=64, proj=64) for _ in range(n_models)]
    lengths = torch.randint(70, 121, (n_models, B))
    x = torch.randn(int(lengths.sum()), D)
    off = (torch.cumsum(lengths.flatten(), 0) - lengths.flatten()).reshape(n_models, B)
    affine = (torch.rand(n_models, D) + 0.5, torch.randn(n_models, D))

    def step():
        hs = LSTMEncoder.stacked_forward(encs, x, off, lengths, int(lengths.max()), affine)
        sum(h.sum() for h in hs).backward()

    times = []
    for i in range(repeats + 2):
        t = time.perf_counter()
        step()
        if i >= 2:  # the first two warm the allocator and the kernel up
            times.append(time.perf_counter() - t)
    print(f"{n_models} models, batch {B}, {D}-d rows: {np.median(times) * 1e3:.1f} ms per step (median of {repeats})")


def optimizer_times(n_models: int, repeats: int = 50, D: int = 1764) -> None:
    """The optimiser step of ``n_models`` models shaped as mad_hog_lstm's (Adam): each model's own optimiser one
    after another, against lockstep's shared ``foreach`` optimiser; CPU seconds of one thread (so that a machine
    shared with other jobs still gives the ratio), interleaved, the same gradients."""
    from manipred.models.module import ManipulationModule
    from manipred.core.contract import Dims
    from manipred.training import lockstep

    torch.set_num_threads(1)
    jobs = []
    for i in range(n_models):
        torch.manual_seed(i)
        m = ManipulationModule(encoder={"name": "lstm", "proj": 64, "hidden": 64}, heads={"action": {"name": "action"}},
                               optimizer=lambda p: torch.optim.Adam(p, lr=0.001))
        m.build(Dims(input_dim=D, class_names=[f"o/a{k}" for k in range(5)], n_forces=4,
                     fingers=["ring", "middle", "pointer", "thumb"]))
        for p in m.parameters():
            p.grad = torch.randn_like(p)
        jobs.append(lockstep.Job(m, [], 0, 1, 10, optimizer=m.configure_optimizers()))
    own = [j.optimizer for j in jobs]
    shared = [o for o, _ in lockstep._shared_optimizers(jobs)]
    times = {"own": [], "shared": []}
    for i in range(repeats + 2):
        for name, opts in (("own", own), ("shared", shared)):
            t = time.process_time()
            for o in opts:
                o.step()
            if i >= 2:
                times[name].append(time.process_time() - t)
    a, b = (np.median(times[k]) * 1e3 for k in ("own", "shared"))
    print(f"{n_models} models: own optimisers {a:.1f} ms, shared foreach {b:.1f} ms per step (CPU, median of "
          f"{repeats}); {a / b:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/mad_hog_lstm.yaml")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--paths", nargs="+", default=["lockstep", "lightning"])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", default="runs/loso_speed")
    ap.add_argument("--recurrence", type=int, default=0, metavar="N", help="time the recurrence alone, N repeats")
    ap.add_argument("extra", nargs="*", help="after --: more crossval arguments for every path")
    ap.add_argument("--step", type=int, default=0, metavar="N", help="time one lockstep step of N models")
    ap.add_argument("--optimizer", type=int, default=0, metavar="N", help="time the optimiser step of N models")
    a = ap.parse_args()
    if a.optimizer:
        optimizer_times(a.optimizer)
    elif a.step:
        step_times(a.step)
    elif a.recurrence:
        recurrence_times(a.recurrence)
    else:
        crossval_times(a)


if __name__ == "__main__":
    main()
