"""Time to the one-line error for bad values (rejected constructor values, one-action data, zero-epoch fits),
each a fresh ``manipred`` process on a tiny features-only data set, as a user would run it.

    python benchmarks/bad_values.py [--out DIR]   # prints a Markdown table (benchmarks/bad_values.md)
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.conftest import make_feature_dataset  # noqa: E402


def config(tmp: Path, root: Path) -> Path:
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "cache_dir": str(tmp / "cache")},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    path = tmp / f"{root.name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def sweep_file(tmp: Path) -> Path:
    p = tmp / "typo_sweep.yaml"
    p.write_text("name: typo\nmethod: grid\nmetric: {name: acc_video, goal: maximize}\n"
                 "parameters:\n  model.init_args.encoder.hiden: [1, 2]\n")
    return p


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    out = Path(ap.parse_args().out or tempfile.mkdtemp(prefix="bad_values_"))
    feats = config(out, make_feature_dataset(out / "feats", subjects=2, reps=1))
    one = config(out, make_feature_dataset(out / "one", subjects=2, reps=1, actions={"cup": ["drink"]}))
    rows = [("`--model.init_args.optimizer.init_args.lr -1`", ["fit", "--config", feats,
                                                             "--model.init_args.optimizer.init_args.lr", "-1"]),
            ("`--model.init_args.encoder.hidden 0`", ["fit", "--config", feats, "--model.init_args.encoder.hidden", "0"]),
            ("one action per object, `fit`", ["fit", "--config", one]),
            ("one action per object, `test`", ["test", "--config", one]),
            ("`--trainer.max_epochs 0`", ["fit", "--config", feats, "--trainer.max_epochs", "0"]),
            ("a sweep parameter misspelled (`encoder.hiden`), `--dry-run`", ["sweep", "--config", feats, "--sweep",
                                                                           sweep_file(out), "--dry-run"])]
    print("| input | exit status | stderr lines | seconds | the line |\n|---|---:|---:|---:|---|")
    for name, argv in rows:
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "manipred.apps.cli", *map(str, argv)], capture_output=True, text=True,
                           cwd=REPO, env={**__import__("os").environ, "PYTHONPATH": str(REPO), "MANIPRED_WANDB": "0"})
        dt = time.perf_counter() - t
        err = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("Seed set")]
        line = err[-1].replace(str(out), "…") if err else ""
        print(f"| {name} | {r.returncode} | {len(err)} | {dt:.1f} | {line[:110]} |")


if __name__ == "__main__":
    main()
