"""``fit`` and ``crossval``: a plan of one fold or of every fold of the split, trained by ``manipred.training.pipeline``.

fit writes its run directory (metrics.json, report.md, plots/, model.ckpt, config). crossval writes
OUT/folds/<fold>/ (a fit's run directory each) and OUT/metrics.json (the mean over folds, with ``std`` and
per-fold scalars), OUT/report.md, OUT/plots/, OUT/predictions.npz (all folds' test predictions). A fold with
``fold.done`` is never redone, so ``crossval --folds F`` run as separate jobs into one OUT, then ``crossval``
on OUT, aggregates the finished folds without training them again.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Optional

from manipred.core.contract import load_predictions, save_predictions
from manipred.core.io import safe_filename, write_json, write_text

SCALARS = ("acc_frame", "acc_video", "acc_video_macro", "auc_observed", "earliness", "hm", "force_mae", "force_rmse")


def _fold_seconds(done: Path) -> float | None:
    """Wall time of a fold's training share + tuning + test, as recorded in its ``fold.done``."""
    try:
        return json.loads(done.read_text()).get("seconds")
    except (ValueError, AttributeError):
        return None


def run_crossval(argv: list[str], cfg, out: Path, only: list[str] | None = None) -> dict:
    from manipred.features.datamodule import SequenceDataModule
    from manipred.data.splits import select_fold
    from manipred.evaluation.folds import aggregate
    from manipred.evaluation.plots import clear_figures, plot_all
    from manipred.evaluation.report import render_report
    from manipred.training.lightning_cli import summary_line
    from manipred.training.loggers import crossval_group_name, log_crossval_metrics
    from manipred.training.pipeline import DONE, run

    from manipred.core.registry import plain

    plots = cfg.get("plots", True)
    folds = SequenceDataModule(**plain(cfg.data)).all_folds()
    if only:
        folds = [select_fold(folds, int(x) if str(x).lstrip("-").isdigit() else x) for x in only]
    out = Path(out)
    dirs = [(f.name, out / "folds" / safe_filename(f.name)) for f in folds]
    for i, (name, fdir) in enumerate(dirs, 1):
        if (fdir / DONE).is_file():
            print(f"[{i}/{len(dirs)}] {name}: done before, skipped")
    run(argv, dirs, cfg, group=crossval_group_name(out))
    per_fold, seconds, all_preds = {}, {}, []
    for name, fdir in dirs:
        per_fold[name] = json.loads((fdir / "metrics.json").read_text())
        seconds[name] = _fold_seconds(fdir / DONE)
        all_preds += load_predictions(fdir / "predictions.npz")
    agg = aggregate(list(per_fold.values()))
    agg["folds"] = {name: {**{k: m.get(k) for k in SCALARS if k in m}, "seconds": seconds[name]}
                    for name, m in per_fold.items()}
    write_json(out / "metrics.json", agg)
    save_predictions(all_preds, out / "predictions.npz")
    if plots:
        plot_all(all_preds, agg, out / "plots")
    else:
        clear_figures(out / "plots")
    cfgs = sorted(dirs[0][1].glob("lightning_logs/version_*/config.yaml"))
    if cfgs:
        shutil.copyfile(cfgs[-1], out / "config.yaml")
    config_text = (out / "config.yaml").read_text() if (out / "config.yaml").is_file() else None
    title = f"manipred crossval: {len(folds)} folds ({out.name})"
    write_text(out / "report.md", render_report(agg, title, config_text, plots))
    log_crossval_metrics(agg, out)
    print(summary_line(agg, out))
    return agg


def main(argv: list[str]) -> int:
    """Every fold of the config's split (leave-one-subject-out by default): fit + test, then aggregate.
    Everything but ``--out``/``--folds`` is ``fit``'s command line, parsed and checked by fit's own parser
    (every dotted override ``fit`` takes), once, before the first fold; ``--data.fold F`` means ``--folds [F]``."""
    from manipred.core.errors import ConfigError
    from manipred.training.lightning_cli import parse_config
    from manipred.training import parsing
    from manipred.training.parsing import parser

    p = parser("crossval", "Fit and test every fold of the config's split, then aggregate the metrics. Every other "
                            "option is fit's (--config, --trainer.max_epochs 5, --model.init_args.encoder.hidden 32, ...).")
    p.add_argument("--out", default=None, help="run directory (default: the config's trainer.default_root_dir)")
    p.add_argument("--folds", type=Optional[list[str]], default=None, help="only these folds (names or indices)")
    own, fit_args = parsing.split_options(argv, ("--out", "--folds"))
    if any(a in ("-h", "--help") for a in fit_args):
        own, fit_args = [*own, "--help"], []
    a = p.parse_args(own)
    fold, fit_args = parsing.split_options(fit_args, ("--data.fold",))
    if fold:  # crossval sets data.fold per fold: given on the command line it means "only this fold"
        if a.folds is not None:
            raise ConfigError("crossval: give --folds or --data.fold, not both")
        a.folds = [fold[-1].partition("=")[2] if "=" in fold[-1] else fold[-1]]
    cfg = parse_config(["fit", *fit_args])
    out = Path(a.out or cfg.trainer.get("default_root_dir") or "runs/crossval")
    run_crossval(fit_args, cfg, out, only=a.folds)
    return 0
