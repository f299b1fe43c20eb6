"""Leave-one-subject-out training time: today's round-by-round path vs lockstep, in the same run.

Both run ``manipred crossval`` on the same cached features (``--lockstep false`` / ``--lockstep true``, each
in its own subprocess, one after the other, fresh output folders), so each includes what a user waits for:
every fold's final model + its ``tuning.k_inner`` inner tuning models, decision tuning, test and results.
Reported: wall seconds of both and their ratio, s/epoch (wall ÷ max_epochs), peak RSS of each subprocess,
the share of the arithmetic limit (the training FLOPs on valid frames ÷ an fp32 matmul rate measured in this
run with the same threads, ÷ wall), the mean video accuracy of both and the largest difference between the
two paths' test probabilities (they compute the same thing, so it should be float noise).

    nice -n 10 python benchmarks/loso_speed.py --config configs/mad_hog_lstm.yaml --epochs 100 [--seeds 0 1 2]
    python benchmarks/loso_speed.py --config configs/haf_force_lstm.yaml --epochs 100     # force LSTM (SynthHAF)
    python benchmarks/loso_speed.py --config configs/joint_vf.yaml --epochs 100           # joint action + force
    python benchmarks/loso_speed.py --config configs/mad_vf.yaml --epochs 100 \
        -- --model.init_args.force_stage '{config: configs/haf_force_lstm.yaml, ckpt: FORCE.ckpt}'   # V+F
    python benchmarks/loso_speed.py --paths true bf16 --epochs 100   # lockstep fp32 vs lockstep bf16-mixed
    nice -n 10 python benchmarks/loso_speed.py --micro 20     # training steps only, three model kinds
    python benchmarks/loso_speed.py --first-layer 20         # the HOG projection alone: in place vs gathered vs bf16
    python benchmarks/loso_speed.py --recurrence 20          # the recurrence alone, LSTM and GRU: kernel vs Python loop,
                                                             # and one model: nn.LSTM / nn.GRU vs the kernel
    python benchmarks/loso_speed.py --micro 1                # one model's whole step: ManipulationNet vs lockstep of 1
    python benchmarks/loso_speed.py --real-step 20           # a lockstep step: SynthMAD-shaped vs fixed-size batches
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


_NO_KERNEL = {"MANIPRED_LSTM_KERNEL": "0"}  # lockstep's Python loop; round by round, nn.GRU for a GRU
PATHS = {"false": (["--lockstep=false"], {}), "true": (["--lockstep=true"], {}),
         "bf16": (["--lockstep=true", "--trainer.precision=bf16-mixed"], {}),
         "loop": (["--lockstep=true"], _NO_KERNEL),
         "false_python": (["--lockstep=false"], _NO_KERNEL)}  # --paths: crossval's arguments and environment


def matmul_rate(D: int, P: int, rows: int = 1000, repeats: int = 20) -> float:
    """fp32 GFLOP/s of the projection's matmul (rows × D @ D × P), best of ``repeats``."""
    x, w = torch.randn(rows, D), torch.randn(D, P)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        x @ w
        best = min(best, time.perf_counter() - t)
    return 2 * rows * D * P / best / 1e9


def run(args: list[str], log: Path, env: dict | None = None) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of ``manipred`` with ``args`` (and ``env`` added) in a subprocess."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "manipred.apps.cli", *args], stdout=f, stderr=subprocess.STDOUT,
                             env={**os.environ, **(env or {})})
        _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise SystemExit(f"{' '.join(args)} failed (exit {status}), see {log}")
    return wall, usage.ru_maxrss / 1024


def _lockstep_step(net, N: int, kind: str = "lstm"):
    """A training step of N lockstep copies of ``net`` (a ``kind`` encoder; stacked weights, lockstep's Adam) on a
    stacked batch."""
    from manipred.training import lockstep
    from manipred.models.stacked import stacked_forward, stacked_loss

    P = {n: torch.stack([p.detach()] * N).requires_grad_(True) for n, p in net.named_parameters()}
    hd = dict(net.heads.items())
    adam = lockstep._optimizer(P, {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0, "decoupled": False})

    def step(sb: dict) -> None:
        out = stacked_forward(kind, hd, P, sb["features"], sb["class_mask"])
        loss = stacked_loss(hd, out, sb)
        adam.zero_grad(set_to_none=True)
        loss.sum().backward()
        adam.step()

    return step


def _stacked_batch(x: torch.Tensor, offs: np.ndarray, lens: np.ndarray) -> dict:
    """N × B sequences read in place from the frame tensor ``x`` (rows ``offs`` on, ``lens`` long), random labels."""
    from manipred.models.stacked import Rows

    N, B = lens.shape
    T = int(lens.max())
    return {"features": Rows(x, offs.tolist(), lens.tolist(), T), "class_mask": torch.ones(N, B, 5, dtype=torch.bool),
            "mask": torch.arange(T)[None, None] < torch.from_numpy(lens)[:, :, None],
            "target": torch.randint(0, 5, (N, B)), "forces": torch.rand(N, B, T, 4),
            "has_forces": torch.ones(N, B, dtype=torch.bool)}


def step_times(D: int, H: int, heads: dict, N: int, T: int = 100, B: int = 10, repeats: int = 5,
               kind: str = "lstm") -> tuple[float, float]:
    """(seconds per training step of one model through ``ManipulationNet`` + torch Adam, seconds per model-step
    of N models in lockstep), random data of the given sizes, medians of interleaved repeats."""
    from manipred.models.network import ManipulationNet

    torch.manual_seed(0)
    net = ManipulationNet(D, 5, 4, {"name": kind, "hidden": H, "proj": 64}, heads)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    x, cm = torch.randn(B, T, D), torch.ones(B, 5, dtype=torch.bool)
    batch = {"mask": torch.ones(B, T, dtype=torch.bool), "target": torch.randint(0, 5, (B,)),
             "forces": torch.rand(B, T, 4), "has_forces": torch.ones(B, dtype=torch.bool)}

    def single():
        out = net(x, cm)
        loss = sum(net.heads[n].weight * net.heads[n].loss(out[n], batch) for n in out)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step = _lockstep_step(net, N, kind)
    offs = np.arange(N * B).reshape(N, B) * T
    sb = {**_stacked_batch(torch.randn(N * B * T, D), offs, np.full((N, B), T)),
          **{k: torch.stack([v] * N) for k, v in batch.items()}}

    a, b = [], []
    single(), step(sb)
    for _ in range(repeats):
        t = time.perf_counter()
        single()
        a.append(time.perf_counter() - t)
        t = time.perf_counter()
        step(sb)
        b.append((time.perf_counter() - t) / N)
    return float(np.median(a)), float(np.median(b))


def real_step(N: int, B: int = 10, D: int = 1764, rows: int = 56_525, repeats: int = 12) -> None:
    """One lockstep step of N HOG LSTM-64 models on SynthMAD-shaped batches (lengths 70–110, rows scattered
    through a ``rows``-row frame tensor, as SynthMAD's 625 sequences) vs the fixed-size step of ``--micro``
    (T 100, contiguous rows), interleaved, medians of ``repeats``, fresh batches every step."""
    from manipred.models.network import ManipulationNet

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    step = _lockstep_step(ManipulationNet(D, 5, 4, {"name": "lstm", "hidden": 64, "proj": 64}, {"action": "action"}), N)
    x = torch.randn(rows, D)

    def batch(shaped: bool) -> dict:
        if shaped:
            return _stacked_batch(x, rng.integers(1, rows - 110, size=(N, B)), rng.integers(70, 111, size=(N, B)))
        return _stacked_batch(x, 1 + np.arange(N * B).reshape(N, B) * 100, np.full((N, B), 100))

    times = {True: [], False: []}
    step(batch(True)), step(batch(False))
    for _ in range(repeats):
        for shaped in (True, False):
            sb = batch(shaped)
            t = time.perf_counter()
            step(sb)
            times[shaped].append(time.perf_counter() - t)
    a, b = (float(np.median(times[k])) for k in (True, False))
    print(f"threads {torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}; step of {N} models: SynthMAD-shaped "
          f"batches {a * 1e3:.0f} ms, fixed T 100 {b * 1e3:.0f} ms -> {a / b:.2f}x")


def micro(N: int) -> None:
    D = 1764
    for name, H, heads, kind in (("action LSTM 64 (mad_hog_lstm)", 64, {"action": "action"}, "lstm"),
                                 ("force LSTM 128 (haf_force_lstm)", 128, {"force": "force"}, "lstm"),
                                 ("joint LSTM 128, action + force (joint_vf)", 128, {"action": "action", "force": "force"}, "lstm"),
                                 ("action GRU 64 (mad_hog_lstm with encoder gru)", 64, {"action": "action"}, "gru")):
        one, many = step_times(D, H, heads, N, kind=kind)
        print(f"{name}: one model {one * 1e3:.1f} ms/step, {N} in lockstep {many * 1e3:.1f} ms per model-step "
              f"-> {one / many:.2f}x", flush=True)


def recurrence_times(N: int, B: int = 10, T: int = 150, H: int = 64, repeats: int = 7) -> None:
    """The stacked recurrence alone (forward + backward of N models, B × T, hidden H), LSTM and GRU: the compiled
    kernel (``lstm_kernel.cpp``, what lockstep runs) against the Python loop it falls back to, interleaved,
    medians of ``repeats``."""
    from manipred.models import recurrence

    compiled = recurrence.compiled
    if compiled(torch.zeros(1)) is None:
        raise SystemExit("the kernel is not built here: nothing to compare")
    torch.manual_seed(0)
    for kind, gates, fn in (("lstm", 4, recurrence.lstm), ("gru", 3, recurrence.gru)):
        gi = torch.randn(N, B, T, gates * H, requires_grad=True)
        args = [gi, (0.1 * torch.randn(N, gates * H, H)).requires_grad_(True)]
        if kind == "gru":
            args.append(torch.zeros(N, gates * H, requires_grad=True))
        dout = torch.randn(N, B, T, H)
        times = {"kernel": [], "loop": []}
        for rep in range(repeats + 1):
            for path in times:
                recurrence.compiled = compiled if path == "kernel" else (lambda x: None)
                t = time.perf_counter()
                fn(*args).backward(dout)
                if rep:  # the first round warms up
                    times[path].append(time.perf_counter() - t)
        recurrence.compiled = compiled
        k, p = (float(np.median(times[x])) for x in ("kernel", "loop"))
        print(f"{kind} recurrence, {N} models × {B} × {T} frames, hidden {H}, forward + backward: kernel {k * 1e3:.0f} ms, "
              f"Python loop {p * 1e3:.0f} ms -> {p / k:.2f}x", flush=True)
    # one model (what a GRUEncoder fit runs): torch's nn module against the kernel with N = 1, 64-d input, T 100
    import torch.nn.functional as F

    for kind, cell, fn in (("lstm", torch.nn.LSTM, recurrence.lstm), ("gru", torch.nn.GRU, recurrence.gru)):
        m = cell(64, H, batch_first=True)
        x, dout = torch.randn(B, 100, 64, requires_grad=True), torch.randn(B, 100, H)

        def module():
            m(x)[0].backward(dout)

        def kernel():
            b = m.bias_ih_l0 + m.bias_hh_l0 if kind == "lstm" else m.bias_ih_l0
            args = [F.linear(x, m.weight_ih_l0, b)[None], m.weight_hh_l0[None]]
            fn(*args, *([m.bias_hh_l0[None]] if kind == "gru" else []))[0].backward(dout)

        times = {module: [], kernel: []}
        for rep in range(3 * repeats + 1):
            for f in times:
                t = time.perf_counter()
                f()
                if rep:
                    times[f].append(time.perf_counter() - t)
        a, b = (float(np.median(times[f])) for f in (module, kernel))
        print(f"{kind}, one model × {B} × 100 frames, hidden {H}, forward + backward: nn.{cell.__name__} {a * 1e3:.1f} ms, "
              f"kernel {b * 1e3:.1f} ms -> {a / b:.2f}x", flush=True)


def first_layer(N: int, B: int = 10, D: int = 1764, O: int = 64, repeats: int = 5) -> None:
    """The first layer of N lockstep models (forward + weight gradient; HOG D → O, B sequences of 100–150 frames
    each from a 93 750-row frame tensor, as SynthMAD's): read in place, one matmul per sequence (``stacked.Rows``,
    what lockstep does), against the rows gathered into one N×(B·T)×D buffer and one batched matmul each way."""
    from manipred.models.stacked import Rows, _first, _RowsLinear

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    x = torch.randn(93_750, D)
    lens, offs = rng.integers(100, 151, size=(N, B)), rng.integers(1, 93_750 - 150, size=(N, B))
    T = int(lens.max())
    rows = Rows(x, offs.tolist(), lens.tolist(), T)
    rows16 = Rows(x.bfloat16(), offs.tolist(), lens.tolist(), T, torch.empty(N * B * T * D, dtype=torch.bfloat16))
    w, b = (torch.randn(N, O, D) * 0.01).requires_grad_(True), torch.zeros(N, O, requires_grad=True)
    idx = torch.zeros(N, B, T, dtype=torch.long)  # row 0 stands for padding
    for n in range(N):
        for k in range(B):
            idx[n, k, :lens[n, k]] = torch.arange(offs[n, k], offs[n, k] + lens[n, k])
    idx, G = idx.view(N, B * T), torch.empty(N, B * T, D)

    def in_place():
        _RowsLinear.apply(w, b, rows).sum().backward()

    def bf16():
        _first(rows16, w, b).sum().backward()

    def gather():
        for n in range(N):
            torch.index_select(x, 0, idx[n], out=G[n])

    def batched():
        with torch.no_grad():
            out = torch.baddbmm(b[:, None], G, w.transpose(1, 2))
            torch.bmm(torch.ones_like(out).transpose(1, 2), G)

    flops = 2 * 2 * float(lens.sum()) * D * O
    times = {f.__name__: [] for f in (in_place, gather, batched, bf16)}
    in_place(), gather(), batched(), bf16()  # warm-up
    for _ in range(repeats):
        for f in (in_place, gather, batched, bf16):
            t = time.perf_counter()
            f()
            times[f.__name__].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"threads {torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}, matmul rate "
          f"{matmul_rate(D, O, rows=1500):.1f} GFLOP/s, first layer of {N} models: {flops / 1e9:.1f} GFLOP on valid frames")
    print(f"in place (per sequence): {med['in_place'] * 1e3:.1f} ms = {flops / med['in_place'] / 1e9:.1f} GFLOP/s; "
          f"gathered: copy {med['gather'] * 1e3:.1f} ms + batched matmuls {med['batched'] * 1e3:.1f} ms = "
          f"{(med['gather'] + med['batched']) * 1e3:.1f} ms -> {med['in_place'] / (med['gather'] + med['batched']):.2f}x")
    print(f"bf16 (precision bf16-mixed: gathered bf16 rows, bf16 bmm each way): {med['bf16'] * 1e3:.1f} ms = "
          f"{flops / med['bf16'] / 1e9:.1f} GFLOP/s -> {med['in_place'] / med['bf16']:.2f}x the fp32 in-place layer")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/mad_hog_lstm.yaml")
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--out", default="runs/loso_speed")
    ap.add_argument("--paths", nargs="+", default=["false", "true"], choices=sorted(PATHS),
                    help="what to time, each against the first: false = round by round, true = lockstep, "
                         "bf16 = lockstep with trainer.precision bf16-mixed, loop = lockstep with the Python code "
                         "instead of the compiled kernel (MANIPRED_LSTM_KERNEL=0), false_python = round by round without it "
                         "(a GRU encoder then trains through nn.GRU)")
    ap.add_argument("--micro", type=int, default=0, metavar="N",
                    help="only time training steps (random data, D=1764, B=10, T=100): one model vs N in lockstep")
    ap.add_argument("--real-step", type=int, default=0, metavar="N",
                    help="only time one step of N lockstep models: SynthMAD-shaped batches vs the fixed-size step")
    ap.add_argument("--recurrence", type=int, default=0, metavar="N",
                    help="only time the recurrence of N lockstep models, LSTM and GRU: compiled kernel vs Python loop")
    ap.add_argument("--first-layer", type=int, default=0, metavar="N",
                    help="only time the first layer of N lockstep models: in place (today) vs gathered + bmm")
    ap.add_argument("extra", nargs="*", help="after --: more crossval arguments for both paths (V+F's force_stage)")
    a = ap.parse_args()
    if a.recurrence:
        print(f"threads {torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}")
        recurrence_times(a.recurrence)
        return
    if a.first_layer:
        first_layer(a.first_layer)
        return
    if a.real_step:
        real_step(a.real_step)
        return
    if a.micro:
        print(f"threads {torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}")
        micro(a.micro)
        return
    import yaml

    from manipred.core.contract import load_predictions
    from manipred.features.datamodule import SequenceDataModule
    from manipred.data.splits import select_fold

    from manipred.models.lstm_kernel import kernel, why

    if kernel() is None:  # built (once per machine and source) before anything is timed
        print(f"lockstep runs the Python loop: {why()}", flush=True)
    cfg = yaml.safe_load(Path(a.config).read_text())
    dm = SequenceDataModule(**cfg["data"])
    dm.prepare_data()  # the cache is filled before anything is timed
    folds = dm.all_folds()
    init = cfg["model"]["init_args"]
    enc, heads = init["encoder"], init.get("heads") or {"action": {"name": "action"}}
    H, P = int(enc.get("hidden", 64)), int(enc.get("proj", 64))
    gates = 4 if enc.get("name", "lstm") == "lstm" else 3
    D = int(np.load(next(iter(dm.feature_paths.values())), mmap_mode="r").shape[1])
    if init.get("force_stage") or any("force_stage" in x for x in a.extra):
        D += 4  # V+F: the frozen stage's 4 forces are appended (its own forward is not counted)
    out_dim = (len(dm.load().class_names) if "action" in heads else 0) + (4 if "force" in heads else 0)
    per_frame = 2 * D * P * 2 + 2 * P * gates * H * 3 + 2 * H * gates * H * 3 + 2 * H * out_dim * 3
    # inner tuning models only where there is an action decision to tune (a force-only model has none)
    k_inner = int((cfg.get("tuning") or {}).get("k_inner", 3)) if "action" in heads else 0
    frames = 0  # valid training frames per epoch, all models (final + inner)
    from manipred.training.inner_cv import inner_folds

    for f in folds:
        sel = select_fold(folds, f.name)
        recs = [dm.load().records[i] for i in sel.train]
        frames += sum(r.n_frames for r in recs)
        items = [{"meta": {"subject": r.subject}, "target": 0} for r in recs]
        for tr, _ in (inner_folds(items, k_inner, int(cfg.get("seed_everything", 0))) if k_inner else ()):
            frames += sum(recs[j].n_frames for j in tr)
    flops = frames * a.epochs * per_frame
    rate = matmul_rate(D, P)
    print(f"threads {torch.get_num_threads()}, matmul {rate:.1f} GFLOP/s; {len(folds)} folds × (1 + {k_inner}) models, "
          f"{a.epochs} epochs, {flops / 1e12:.2f} TFLOP of training arithmetic -> limit {flops / rate / 1e9:.1f} s",
          flush=True)
    scores = (["acc_video", "acc_frame"] if "action" in heads else []) + (["force_mae", "force_rmse"] if "force" in heads else [])
    rows = []
    for seed in a.seeds:
        res = {}
        for path in a.paths:
            out = Path(a.out) / f"seed{seed}_lockstep_{path}"
            if out.exists():
                import shutil

                shutil.rmtree(out)
            run_cfg = Path(str(out) + ".yaml")  # the config with this run's epochs and seed
            run_cfg.parent.mkdir(parents=True, exist_ok=True)
            run_cfg.write_text(yaml.safe_dump({**cfg, "seed_everything": seed,
                                               "trainer": {**cfg["trainer"], "max_epochs": a.epochs}}))
            load0 = os.getloadavg()[0]
            args, env = PATHS[path]
            wall, rss = run(["crossval", "--config", str(run_cfg), "--out", str(out), *args, *a.extra],
                            Path(str(out) + ".log"), env)
            m = json.loads((out / "metrics.json").read_text())
            res[path] = {"wall": wall, "rss": rss, **{k: m[k] for k in scores}, "out": out,
                         "load": (load0, os.getloadavg()[0])}
            print(f"seed {seed} lockstep={path}: {wall:.1f} s ({wall / a.epochs:.2f} s/epoch), peak RSS {rss:.0f} MiB, "
                  + ", ".join(f"{k} {m[k]:.4f}" if m[k] is not None else f"{k} none" for k in scores) + f", load {load0:.1f}->{os.getloadavg()[0]:.1f}",
                  flush=True)
        old = res[a.paths[0]]
        for path in a.paths[1:]:
            new = res[path]
            pa, pb = load_predictions(old["out"] / "predictions.npz"), load_predictions(new["out"] / "predictions.npz")
            what = "probs" if "action" in heads else "forces"
            diff = max(float(np.abs(getattr(x, what) - getattr(y, what)).max()) for x, y in zip(pa, pb))
            print(f"seed {seed}: {path} against {a.paths[0]}: ratio {old['wall'] / new['wall']:.2f}x; share of the "
                  f"fp32 arithmetic limit {flops / rate / 1e9 / old['wall']:.3f} -> {flops / rate / 1e9 / new['wall']:.3f}; "
                  f"max |{what} difference| {diff:.2e}", flush=True)
        rows.append(res)
    if rows and len(a.paths) > 1:
        for k in scores:
            print(f"{k}: " + ", ".join(f"{p} {np.mean([r[p][k] for r in rows]):.4f} ± {np.std([r[p][k] for r in rows]):.4f}"
                                       for p in a.paths) + f" ({len(rows)} seeds)")


if __name__ == "__main__":
    main()
