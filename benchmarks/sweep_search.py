"""TPE vs random search: best-trial acc_video of a 16-trial sweep over the quickstart, for 3 sweep seeds.

    nice -n 10 python benchmarks/sweep_search.py [--trials 16] [--seeds 0 1 2] [--epochs 15] [--out DIR]

Both methods sweep the same space (configs/sweeps/quickstart_tpe.yaml's parameters, no pruner, so the
comparison is of the samplers alone), with a fixed decision rule (``decision: {name: stable, k: 5,
threshold: 0.5}``: no inner tuning models) and ``--epochs`` epochs per trial; one worker each, one after the
other. Prints a markdown table: best acc_video per seed and method, and the mean over the seeds.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--out", default="runs/sweep_search")
    a = ap.parse_args()
    out = Path(a.out)
    space = yaml.safe_load((REPO / "configs/sweeps/quickstart_tpe.yaml").read_text())["parameters"]
    space["trainer.max_epochs"] = a.epochs
    base = out / "base.yaml"
    out.mkdir(parents=True, exist_ok=True)
    cfg = yaml.safe_load((REPO / "configs/quickstart.yaml").read_text())
    cfg["decision"] = {"name": "stable", "k": 5, "threshold": 0.5}
    cfg["plots"] = False
    base.write_text(yaml.safe_dump(cfg, sort_keys=False))
    best: dict[str, list[float]] = {"random": [], "tpe": []}
    for seed in a.seeds:
        for method in ("random", "tpe"):
            name = f"{method}-s{seed}"
            spec = out / f"{name}.yaml"
            spec.write_text(yaml.safe_dump({"name": name, "method": method, "n_trials": a.trials, "seed": seed,
                                            "metric": {"name": "acc_video", "goal": "maximize"},
                                            "parameters": space}, sort_keys=False))
            subprocess.run([sys.executable, "-m", "manipred.apps.cli", "sweep", "--config", str(base), "--sweep",
                            str(spec), "--out", str(out / name)], check=False)
            trials = json.loads((out / name / "trials.json").read_text())["trials"]
            scores = [t["metric"] for t in trials if t["status"] == "done" and t["metric"] is not None]
            best[method].append(max(scores) if scores else float("nan"))
    print("| seed | random best acc_video | tpe best acc_video |")
    print("|---|---|---|")
    for i, seed in enumerate(a.seeds):
        print(f"| {seed} | {best['random'][i]:.3f} | {best['tpe'][i]:.3f} |")
    print(f"| mean | {statistics.mean(best['random']):.3f} | {statistics.mean(best['tpe']):.3f} |")


if __name__ == "__main__":
    main()
