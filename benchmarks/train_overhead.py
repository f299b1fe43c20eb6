"""Training overhead: the paper's LSTM trained through ``manipred fit`` vs a bare PyTorch loop doing the same.

    nice -n 10 python benchmarks/train_overhead.py [--epochs 5] [--repeats 3] [--profile] [--out benchmarks/train_overhead.md]

Data (generated once into ``--data``, default /tmp/manipred_train_overhead, reused while its parameters match):
625 features-only sequences in the manipred layout (dataset.json + manifest.csv + features/*.npy, as
``tests/conftest.py::make_feature_dataset`` writes them): 5 subjects × 5 objects × 5 actions (MAD's vocabulary,
25 classes) × 5 repetitions, 80–120 frames, 4096-d float32 (VGG16 fc7-sized): a subject style + a class
prototype that ramps in after the touching frame + noise. ~1 GB on disk.

Model (both sides): linear projection 4096 → 64, 1-layer LSTM 64, per-frame linear softmax over the 25 classes
restricted to the object's 5 actions (``label_space: object``), cross-entropy at every valid frame, Adam lr 1e-3,
batch 10, shuffled, padded to the longest sequence of the batch. One leave-one-subject-out fold (the framework's
default ``fold: -1``: train on 4 subjects = 500 sequences, 50 batches an epoch; test on the 5th).

* framework: ``manipred fit --config <cfg>`` in a subprocess (MANIPRED_WANDB=0, so CSV logger only; the
  default per-epoch checkpoint, test on the held-out fold and results/report/plots writing after fit all
  included in its wall time). Seconds per epoch come from a tiny callback (``EpochClock``, this file) that
  records when each training epoch starts and when training ends, so an epoch's time includes its data loading,
  logging and checkpoint writing.
* bare: a plain ``for`` loop in a subprocess (same threads): features loaded into RAM once (timed apart),
  per epoch a seeded shuffle, batches of 10 padded with ``torch.zeros`` + copy, forward, masked cross-entropy,
  ``backward``, ``Adam.step``. No logging, no checkpoints, no metrics.

Figures: median over ``--repeats`` runs (framework and bare alternate) of the mean seconds per epoch over
``--epochs`` epochs; ratio framework / bare (goal ≤ 1.3×); the extrapolation to the paper's protocol,
5 folds × 100 epochs = 5 × (fixed per-fold cost + 100 × s/epoch), is stated as such (goal < 10 min).
``--profile`` runs one more framework fit under cProfile and lists what dominates.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import datetime as dt
import json
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- train_overhead:begin -->", "<!-- train_overhead:end -->"
DATA_PARAMS = {"subjects": 5, "reps": 5, "dim": 4096, "frames": [80, 120], "seed": 0, "version": 1}

try:  # the callback must import without Lightning when the bare loop runs
    import lightning.pytorch as _pl

    class EpochClock(_pl.Callback):
        """Wall-clock stamps (``time.perf_counter``, CLOCK_MONOTONIC: comparable across processes) of the
        callback's construction (imports and CLI done), fit start (data set up), each training epoch's start and
        the end of training, written as JSON at the end of training. ``profile``: a path to dump a cProfile of
        the training loop only (on_train_start .. on_train_end) to."""

        def __init__(self, out: str, profile: str | None = None) -> None:
            self.out, self.profile, self._prof = out, profile, None
            self.t = {"epoch_start": [], "cpu": [], "t_init": time.perf_counter()}

        def on_fit_start(self, trainer, pl_module) -> None:
            self.t["fit_start"] = time.perf_counter()

        def on_train_start(self, trainer, pl_module) -> None:
            if self.profile:
                import cProfile

                self._prof = cProfile.Profile()
                self._prof.enable()

        def on_train_epoch_start(self, trainer, pl_module) -> None:
            self.t["epoch_start"].append(time.perf_counter())
            self.t["cpu"].append(time.process_time())

        def on_train_end(self, trainer, pl_module) -> None:
            self.t["train_end"] = time.perf_counter()
            self.t["cpu"].append(time.process_time())
            if self._prof is not None:
                self._prof.disable()
                self._prof.dump_stats(self.profile)
            Path(self.out).write_text(json.dumps(self.t))
except ImportError:  # pragma: no cover
    pass


def load() -> float:
    return os.getloadavg()[0]


def machine() -> dict:
    import torch

    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = re.search(r"Model name:\s*(.+)", out).group(1).strip()
    except Exception:  # noqa: BLE001
        model = platform.processor() or platform.machine()
    import lightning

    return {"cpu": model, "cpus": os.cpu_count(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "lightning": lightning.__version__, "python": platform.python_version(),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"), "nice": os.nice(0),
            "date": dt.datetime.now().strftime("%Y-%m-%d %H:%M")}


# ------------------------------------------------------------------------------------------------ data
def make_dataset(root: Path) -> Path:
    """625 structured 4096-d sequences, features only, in the manipred layout (cf. make_feature_dataset)."""
    from manipred.data.synth import actions as A
    from manipred.data.manifest import write_dataset

    stamp = root / "bench_params.json"
    if stamp.is_file() and json.loads(stamp.read_text()) == DATA_PARAMS and (root / "manifest.csv").is_file():
        return root
    p = DATA_PARAMS
    rng = np.random.default_rng(p["seed"])
    actions = {o: list(a) for o, a in A.VOCABULARIES["mad"].items()}
    (root / "features").mkdir(parents=True, exist_ok=True)
    names = [f"{o}/{a}" for o, acts in actions.items() for a in acts]
    D = p["dim"]
    protos = rng.normal(size=(len(names), D)).astype(np.float32)
    rows = []
    for s in range(p["subjects"]):
        style = rng.normal(scale=0.3, size=D).astype(np.float32)
        for o, acts in actions.items():
            for a in acts:
                c = names.index(f"{o}/{a}")
                for r in range(p["reps"]):
                    T = int(rng.integers(p["frames"][0], p["frames"][1] + 1))
                    touch = int(rng.integers(T // 4, T // 2))
                    ramp = np.clip((np.arange(T) - touch + 8) / 16.0, 0, 1)[:, None].astype(np.float32)
                    x = style + ramp * protos[c] + rng.standard_normal((T, D), dtype=np.float32)
                    sid = f"s{s + 1:02d}_{o}_{a.replace(' ', '-')}_{r}"
                    np.save(root / "features" / f"{sid}.npy", x.astype(np.float32))
                    rows.append({"seq_id": sid, "subject": f"s{s + 1:02d}", "object": o, "action": a,
                                 "n_frames": T, "touch_frame": touch, "fps": 30, "features": f"features/{sid}.npy"})
    write_dataset(root, {"name": "train-overhead-bench", "actions": actions}, rows)
    stamp.write_text(json.dumps(DATA_PARAMS))
    return root


def write_config(root: Path, work: Path, clock: bool = True) -> Path:
    cb = f"""  callbacks:
    - class_path: train_overhead.EpochClock
      init_args: {{out: CLOCK, profile: PROFILE}}
""" if clock else ""
    cfg = f"""seed_everything: 0
trainer:
  max_epochs: 5
  default_root_dir: {work}/run
  accelerator: cpu
{cb}data:
  dataset: {{name: manifest, root: {root}}}
  split: loso
  fold: -1
  label_space: object
  batch_size: 10
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {{name: lstm, proj: 64, hidden: 64}}
    heads: {{action: {{name: action}}}}
    optimizer: {{class_path: torch.optim.Adam, init_args: {{lr: 0.001}}}}
"""
    path = work / "cfg.yaml"
    path.write_text(cfg)
    return path


# ------------------------------------------------------------------------------------------------ bare
def bare_main(root: Path, epochs: int, out: Path) -> None:
    """The bare loop (run in its own process by ``--bare``)."""
    import torch
    from torch import nn

    from manipred.data.manifest import load_dataset

    t0 = time.perf_counter()  # imports done
    torch.manual_seed(0)
    ds = load_dataset(root)
    names = ds.class_names
    test_subject = sorted({r.subject for r in ds.records})[-1]  # the framework's fold -1 of loso
    train = [r for r in ds.records if r.subject != test_subject]
    feats = [torch.from_numpy(np.load(ds.root / r.features if not Path(r.features).is_absolute() else r.features))
             for r in train]
    target = torch.tensor([names.index(r.label) for r in train])
    cmask = torch.tensor(np.array([[n.split("/", 1)[0] == r.object for n in names] for r in train]))
    t_load = time.perf_counter() - t0

    D, C = feats[0].shape[1], len(names)

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.proj, self.rnn, self.fc = nn.Linear(D, 64), nn.LSTM(64, 64, batch_first=True), nn.Linear(64, C)

        def forward(self, x, m):
            logits = self.fc(self.rnn(self.proj(x))[0])
            return logits.masked_fill(~m[:, None, :], torch.finfo(logits.dtype).min)

    net = Net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    starts, cpu = [], []
    for _ in range(epochs):
        starts.append(time.perf_counter())
        cpu.append(time.process_time())
        order = torch.randperm(len(train), generator=g).tolist()
        for i in range(0, len(order), 10):
            idx = order[i:i + 10]
            lens = [feats[j].shape[0] for j in idx]
            x = torch.zeros(len(idx), max(lens), D)
            mask = torch.zeros(len(idx), max(lens), dtype=torch.bool)
            for b, j in enumerate(idx):
                x[b, :lens[b]] = feats[j]
                mask[b, :lens[b]] = True
            logits = net(x, cmask[idx])
            loss = nn.functional.cross_entropy(logits[mask], target[idx][:, None].expand(mask.shape)[mask])
            opt.zero_grad()
            loss.backward()
            opt.step()
    end = time.perf_counter()
    cpu.append(time.process_time())
    out.write_text(json.dumps({"cpu": cpu, "epoch_start": starts, "train_end": end, "load_s": t_load, "t_imported": t0,
                               "final_loss": float(loss), "threads": torch.get_num_threads()}))


# ------------------------------------------------------------------------------------------------ runs
def env() -> dict:
    e = dict(os.environ, MANIPRED_WANDB="0", WANDB_MODE="disabled", OMP_WAIT_POLICY="PASSIVE")
    e["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parent), e.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return e


def per_epoch(t: dict) -> list[float]:
    s = t["epoch_start"] + [t["train_end"]]
    return [b - a for a, b in zip(s, s[1:])]


def run_framework(cfg: Path, work: Path, epochs: int, k: int, profile: Path | None = None) -> dict:
    clock = work / f"clock{k}.json"
    run_dir = work / f"run{k}"
    cfg_k = work / f"cfg{k}.yaml"
    cfg_k.write_text(cfg.read_text().replace("CLOCK", str(clock)).replace("PROFILE", str(profile) if profile else "null"))
    cmd = [sys.executable, "-m", "manipred.apps.cli", "fit",
           "--config", str(cfg_k), f"--trainer.max_epochs={epochs}", f"--trainer.default_root_dir={run_dir}"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env(), capture_output=True, text=True, cwd=work)
    t1 = time.perf_counter()
    wall = t1 - t0
    if p.returncode != 0:
        raise SystemExit(f"manipred fit failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    t = json.loads(clock.read_text())
    ep = per_epoch(t)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    phases = {"startup": t["t_init"] - t0, "setup": t["fit_start"] - t["t_init"],
              "pre_epoch": t["epoch_start"][0] - t["fit_start"], "train": t["train_end"] - t["epoch_start"][0],
              "post": t1 - t["train_end"]}
    return {"wall": wall, "epochs": ep, "mean_epoch": float(np.mean(ep)), "train": phases["train"], "phases": phases,
            "cpu_epoch": float(np.mean(np.diff(t["cpu"]))), "acc_frame": metrics.get("acc_frame"), "load": load(), "stdout_tail": p.stdout[-300:]}


def run_bare(root: Path, work: Path, epochs: int, k: int) -> dict:
    out = work / f"bare{k}.json"
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--bare", "--data", str(root), "--epochs", str(epochs),
                        "--bare-out", str(out)], env=env(), capture_output=True, text=True)
    t1 = time.perf_counter()
    wall = t1 - t0
    if p.returncode != 0:
        raise SystemExit(f"bare loop failed:\n{p.stderr[-3000:]}")
    t = json.loads(out.read_text())
    ep = per_epoch(t)
    phases = {"startup": t["t_imported"] - t0, "setup": t["load_s"],
              "pre_epoch": t["epoch_start"][0] - t["t_imported"] - t["load_s"],
              "train": t["train_end"] - t["epoch_start"][0], "post": t1 - t["train_end"]}
    return {"wall": wall, "epochs": ep, "mean_epoch": float(np.mean(ep)), "train": phases["train"], "phases": phases,
            "cpu_epoch": float(np.mean(np.diff(t["cpu"]))), "load_s": t["load_s"], "final_loss": t["final_loss"], "threads": t["threads"], "load": load()}


def profile_summary(prof: Path, n: int = 18) -> tuple[str, str]:
    import io
    import pstats

    outs = []
    for key in ("cumulative", "tottime"):
        buf = io.StringIO()
        st = pstats.Stats(str(prof), stream=buf)
        st.strip_dirs().sort_stats(key).print_stats(n)
        outs.append(buf.getvalue())
    return outs[0], outs[1]


def data_path(root: Path, repeats: int) -> dict:
    """One epoch's batches (the framework's fold, shuffle and batch composition), timed per data-path stage:
    the framework's DataLoader + ``collate`` on its memory-mapped items; the same ``collate`` on items preloaded
    into RAM; a bare pad (``torch.zeros`` + copy of the features, mask) from RAM; and Lightning's
    ``move_data_to_device`` (what the trainer applies to every batch, a no-op move on CPU) on the batches."""
    import torch
    from lightning.fabric.utilities.apply_func import move_data_to_device

    from manipred.features.datamodule import SequenceDataModule, collate

    dm = SequenceDataModule(dataset={"name": "manifest", "root": str(root)}, split="loso", fold=-1,
                            label_space="object", batch_size=10)
    dm.setup("fit")
    mm_items = dm.train_items
    ram_items = [{**it, "features": np.array(it["features"], dtype=np.float32)} for it in mm_items]
    ram = [torch.from_numpy(it["features"]) for it in ram_items]
    g = torch.Generator().manual_seed(0)
    order = torch.randperm(len(mm_items), generator=g).tolist()
    batches = [order[i:i + 10] for i in range(0, len(order), 10)]
    dev = torch.device("cpu")

    def fw_loader():
        return [b for b in dm.train_dataloader()]

    def collate_ram():
        return [collate([ram_items[j] for j in idx]) for idx in batches]

    def bare_pad():
        out = []
        for idx in batches:
            lens = [ram[j].shape[0] for j in idx]
            x = torch.zeros(len(idx), max(lens), ram[0].shape[1])
            mask = torch.zeros(len(idx), max(lens), dtype=torch.bool)
            for b, j in enumerate(idx):
                x[b, :lens[b]] = ram[j]
                mask[b, :lens[b]] = True
            out.append((x, mask))
        return out

    res = {k: [] for k in ("loader_mmap", "collate_ram", "bare_pad", "move_to_device")}
    for _ in range(repeats):
        t = time.perf_counter(); got = fw_loader(); res["loader_mmap"].append(time.perf_counter() - t)
        t = time.perf_counter(); collate_ram(); res["collate_ram"].append(time.perf_counter() - t)
        t = time.perf_counter(); bare_pad(); res["bare_pad"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for b in got:
            move_data_to_device(b, dev)
        res["move_to_device"].append(time.perf_counter() - t)
        del got
    return {k: float(statistics.median(v)) for k, v in res.items()} | {"batches": len(batches), "load": load()}


# ------------------------------------------------------------------------------------------------ report
def report(info, args, fw, bare, runtime, load0, load1, prof_text, dp=None) -> str:
    med = lambda xs: float(statistics.median(xs))  # noqa: E731
    fw_ep, bare_ep = med([r["mean_epoch"] for r in fw]), med([r["mean_epoch"] for r in bare])
    fw_steady = med([med(r["epochs"][1:]) if len(r["epochs"]) > 1 else r["epochs"][0] for r in fw])
    bare_steady = med([med(r["epochs"][1:]) if len(r["epochs"]) > 1 else r["epochs"][0] for r in bare])
    ratio = fw_ep / bare_ep
    E = args.epochs
    ph = lambda runs, k: med([r["phases"][k] for r in runs])  # noqa: E731
    # the paper's protocol through `manipred crossval` (folds run in one process): imports once, then per fold
    # setup + 100 epochs + test/results; a separate `manipred fit` per fold would pay the start-up 5 times
    fw_fold = ph(fw, "setup") + ph(fw, "pre_epoch") + ph(fw, "post")
    fw_proj = ph(fw, "startup") + 5 * (fw_fold + 100 * fw_ep)
    fw_proj_sep = 5 * (ph(fw, "startup") + fw_fold + 100 * fw_ep)
    bare_proj = ph(bare, "startup") + 5 * (ph(bare, "setup") + 100 * bare_ep)
    L = ["## Training overhead (`benchmarks/train_overhead.py`)\n"]
    L.append(f"- command: `nice -n 10 python benchmarks/train_overhead.py --epochs {E} --repeats {args.repeats}"
             f"{' --profile' if args.profile else ''}` (OMP_WAIT_POLICY={info['omp_wait_policy']}, nice {info['nice']}, "
             f"MANIPRED_WANDB=0)")
    L.append(f"- machine: {info['cpu']}, {info['cpus']} logical CPUs; torch {info['torch']} ({info['torch_threads']} "
             f"threads), lightning {info['lightning']}, python {info['python']}")
    L.append(f"- date {info['date']}, runtime {runtime:.0f} s; load average (1 min) at start {load0:.2f}, at end "
             f"{load1:.2f}, after each run: framework {', '.join(format(r['load'], '.2f') for r in fw)}; bare "
             f"{', '.join(format(r['load'], '.2f') for r in bare)}. **The 2 cores were shared with other jobs"
             f"**: absolute times are pessimistic; the ratio compares runs interleaved in time.")
    L.append(f"- data: 625 sequences × 80–120 frames × 4096-d float32 (5 subjects, 25 classes), one LOSO fold "
             f"(500 train sequences = 50 batches of 10 an epoch, 125 test); {E} epochs per run, median of "
             f"{args.repeats} runs per side\n")
    L.append("| | s/epoch (mean of the run's epochs) | s/epoch (median of epochs 2..E) | ratio s/epoch vs bare |")
    L.append("|---|---:|---:|---:|")
    L.append(f"| bare PyTorch loop | {bare_ep:.3f} | {bare_steady:.3f} | 1.00× |")
    L.append(f"| `manipred fit` | {fw_ep:.3f} | {fw_steady:.3f} | **{ratio:.2f}×** (epochs 2..E: "
             f"{fw_steady / bare_steady:.2f}×) |")
    L.append("")
    L.append("Whole-process phases (s, medians): start-up = interpreter + imports (+ CLI parsing and instantiation "
             "for the framework); setup = data (framework: `SequenceDataModule.setup`, 625 memory-mapped .npy; "
             "bare: reading the 500 training sequences into RAM); first epoch start = the rest until training "
             "starts; post = after the last epoch until the process exits (framework: model.ckpt, test fold, "
             "metrics/report/plots).\n")
    L.append("| | start-up | setup | until first epoch | training (E epochs) | post | process wall |")
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    for name, runs in (("bare", bare), ("`manipred fit`", fw)):
        L.append(f"| {name} | {ph(runs, 'startup'):.1f} | {ph(runs, 'setup'):.2f} | {ph(runs, 'pre_epoch'):.2f} | "
                 f"{ph(runs, 'train'):.1f} | {ph(runs, 'post'):.1f} | {med([r['wall'] for r in runs]):.1f} |")
    L.append("")
    fw_cpu, bare_cpu = med([r["cpu_epoch"] for r in fw]), med([r["cpu_epoch"] for r in bare])
    L.append(f"CPU seconds per epoch (this process, all threads; less sensitive to the other job than wall time): "
             f"bare {bare_cpu:.2f}, framework {fw_cpu:.2f} (**{fw_cpu / bare_cpu:.2f}×**). Wall/CPU: bare "
             f"{bare_ep / bare_cpu:.2f}, framework {fw_ep / fw_cpu:.2f} (0.5 would be both cores fully ours).\n")
    if dp:
        b = dp["bare_pad"]
        L.append(f"Data path of one epoch ({dp['batches']} batches, same fold and shuffle), timed in the parent "
                 f"process (median of {args.repeats}; load {dp['load']:.2f}):\n")
        L.append("| stage | s/epoch | vs bare pad |")
        L.append("|---|---:|---:|")
        for k, name in (("bare_pad", "bare pad from RAM (`torch.zeros` + copy, mask)"),
                        ("collate_ram", "framework `collate` on items preloaded into RAM"),
                        ("loader_mmap", "framework DataLoader + `collate` on its memory-mapped items (what fit runs)"),
                        ("move_to_device", "Lightning `move_data_to_device` on those batches (CPU: no-op move)")):
            L.append(f"| {name} | {dp[k]:.3f} | {dp[k] / b:.2f}× |")
        L.append("")
    verdict = "met" if ratio <= 1.3 else f"missed by {ratio - 1.3:.2f}× ({ratio:.2f}× vs ≤ 1.3×)"
    L.append(f"- goal framework ≤ 1.3× bare s/epoch: **{verdict}**")
    pv = "met" if fw_proj < 600 else f"missed by {fw_proj - 600:.0f} s"
    L.append(f"- **extrapolation** (from {E}-epoch runs, not measured): leave-one-subject-out 5 folds × 100 epochs "
             f"through `manipred crossval` (one process) = start-up + 5 × (setup + until first epoch + post + "
             f"100 × s/epoch) = {ph(fw, 'startup'):.1f} + 5 × ({fw_fold:.1f} + 100 × {fw_ep:.3f}) = "
             f"**{fw_proj:.0f} s ({fw_proj / 60:.1f} min)**; goal < 10 min: **{pv}**. Five separate `manipred fit` "
             f"processes: {fw_proj_sep:.0f} s ({fw_proj_sep / 60:.1f} min). Bare loop, same protocol: "
             f"{bare_proj:.0f} s ({bare_proj / 60:.1f} min). Assumes every fold's epoch costs the same (the folds' "
             f"training frames differ by a few %) and the load seen here.")
    L.append(f"- per-epoch times of each run (s): framework " +
             "; ".join(" ".join(f"{e:.2f}" for e in r["epochs"]) for r in fw) +
             " — bare " + "; ".join(" ".join(f"{e:.2f}" for e in r["epochs"]) for r in bare))
    L.append(f"- sanity: framework test acc_frame after {E} epochs {', '.join(str(round(r['acc_frame'], 3)) for r in fw if r['acc_frame'] is not None)}; "
             f"bare final batch loss {', '.join(format(r['final_loss'], '.3f') for r in bare)}")
    if prof_text:
        L.append("\n<details><summary>cProfile of the training loop of one more framework fit (on_train_start .. "
                 "on_train_end; top by cumulative, then by own time)</summary>\n")
        L.append("```\n" + prof_text.strip() + "\n```\n</details>")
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
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--data", default="/tmp/manipred_train_overhead")
    ap.add_argument("--profile", action="store_true", help="one more framework fit under cProfile")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "train_overhead.md"), help="'-' = print only")
    ap.add_argument("--json", default=None)
    ap.add_argument("--bare", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--bare-out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bare:
        bare_main(Path(args.data), args.epochs, Path(args.bare_out))
        return 0
    t0, load0 = time.perf_counter(), load()
    info = machine()
    td = time.perf_counter()
    root = make_dataset(Path(args.data))
    print(f"dataset ready in {time.perf_counter() - td:.1f}s: {root}", flush=True)
    fw, bare = [], []
    prof_text = ""
    with tempfile.TemporaryDirectory(prefix="manipred_train_overhead_") as d:
        work = Path(d)
        cfg = write_config(root, work)
        for k in range(args.repeats):
            fw.append(run_framework(cfg, work, args.epochs, k))
            bare.append(run_bare(root, work, args.epochs, k))
            print(f"repeat {k}: framework {fw[-1]['mean_epoch']:.3f} s/epoch (wall {fw[-1]['wall']:.1f}s), "
                  f"bare {bare[-1]['mean_epoch']:.3f} s/epoch (wall {bare[-1]['wall']:.1f}s), load {load():.2f}",
                  flush=True)
        if args.profile:
            prof = work / "train.prof"
            run_framework(cfg, work, args.epochs, 99, profile=prof)
            cum, tot = profile_summary(prof)
            prof_text = cum + "\n" + tot
            (Path(args.json).with_suffix(".prof.txt") if args.json else Path("/tmp/train_overhead.prof.txt")).write_text(prof_text)
    dp = data_path(root, args.repeats)
    print(f"data path: {dp}", flush=True)
    runtime, load1 = time.perf_counter() - t0, load()
    section = report(info, args, fw, bare, runtime, load0, load1, prof_text, dp)
    print(section)
    if args.out != "-":
        splice(Path(args.out), section)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "framework": fw, "bare": bare, "data_path": dp,
                                               "load": [load0, load1]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
