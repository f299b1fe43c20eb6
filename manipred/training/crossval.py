"""``crossval``: every fold of the split trained by ``manipred.training.pipeline`` into OUT/folds/<fold>/, then
the mean over folds in OUT. A fold with ``fold.done`` is never redone, so ``crossval --folds F`` jobs into one
OUT, then ``crossval`` on OUT, aggregate the finished folds without training them again.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from manipred.core.contract import DONE
from manipred.core.errors import ConfigError
from manipred.core.io import safe_filename
from manipred.core.registry import plain
from manipred.data.splits import select_fold
from manipred.features.datamodule import SequenceDataModule
from manipred.training.aggregate import aggregate_runs
from manipred.training.lightning_cli import parse_config
from manipred.training.loggers import crossval_group_name
from manipred.training.parsing import parser, split_options
from manipred.training.pipeline import run, units


def run_crossval(argv: list[str], cfg, out: Path, only: list[str] | None = None) -> dict:
    folds = SequenceDataModule(**plain(cfg.data)).all_folds()
    if only:
        folds = [select_fold(folds, int(x) if str(x).lstrip("-").isdigit() else x) for x in only]
    out = Path(out)
    todo = units(cfg, [(f.name, out / "folds" / safe_filename(f.name)) for f in folds])
    for i, (name, seed, d) in enumerate(todo, 1):
        if (d / DONE).is_file():
            print(f"[{i}/{len(todo)}] {name}{f' seed {seed}' if seed is not None else ''}: done before, skipped")
    run(argv, todo, cfg, group=crossval_group_name(out))
    return aggregate_runs(out, todo, cfg, f"manipred crossval: {len(folds)} folds ({out.name})")


def main(argv: list[str]) -> int:
    """Every fold of the config's split: fit + test, then aggregate. Everything but ``--out``/``--folds`` is fit's
    command line, checked by fit's own parser once, before the first fold; ``--data.fold F`` means ``--folds [F]``."""
    p = parser("crossval", "Fit and test every fold of the config's split, then aggregate the metrics. Every other "
                            "option is fit's (--config, --trainer.max_epochs 5, --model.init_args.encoder.hidden 32, ...).")
    p.add_argument("--out", default=None, help="run directory (default: the config's trainer.default_root_dir)")
    p.add_argument("--folds", type=Optional[list[str]], default=None, help="only these folds (names or indices)")
    own, fit_args = split_options(argv, ("--out", "--folds"))
    if any(a in ("-h", "--help") for a in fit_args):
        own, fit_args = [*own, "--help"], []
    a = p.parse_args(own)
    fold, fit_args = split_options(fit_args, ("--data.fold",))
    if fold:  # crossval sets data.fold per fold: given on the command line it means "only this fold"
        if a.folds is not None:
            raise ConfigError("crossval: give --folds or --data.fold, not both")
        a.folds = [fold[-1].partition("=")[2] if "=" in fold[-1] else fold[-1]]
    cfg = parse_config(["fit", *fit_args])
    out = Path(a.out or cfg.trainer.get("default_root_dir") or "runs/crossval")
    run_crossval(fit_args, cfg, out, only=a.folds)
    return 0
