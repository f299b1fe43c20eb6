"""Cross-validation: fit + test every fold through the same Lightning run as ``fit``, then aggregate.

Layout: OUT/folds/<fold>/ (a normal run directory each: metrics.json, report.md, plots/, model.ckpt,
config) and OUT/metrics.json (the mean over folds, with ``std`` and per-fold scalars), OUT/report.md,
OUT/plots/, OUT/predictions.npz (all folds' test predictions). A fold with ``fold.done`` (JSON: fold name and
wall seconds of its fit + test) is never redone. With ``lockstep`` (default: when the model supports it) the
folds' models are first trained all at once (``manipred.lockstep_cv``); each fold's fit then loads its weights.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Optional

from manipred.contract import load_predictions, save_predictions
from manipred.data.datamodule import SequenceDataModule
from manipred.data.splits import select_fold
from manipred.io import safe_filename, write_json, write_text

SCALARS = ("acc_frame", "acc_video", "acc_video_macro", "auc_observed", "earliness", "hm", "force_mae", "force_rmse")


def _fold_seconds(done: Path) -> float | None:
    """Wall time of a fold's fit + test, as recorded in its ``fold.done`` (None for an older marker)."""
    try:
        return json.loads(done.read_text()).get("seconds")
    except (ValueError, AttributeError):
        return None


def run_crossval(argv: list[str], data: dict, out: Path, only: list[str] | None = None,
                 lockstep: bool | None = None, plots: bool = True) -> dict:
    from manipred.evaluation.folds import aggregate
    from manipred.evaluation.plots import clear_figures, plot_all
    from manipred.evaluation.report import render_report
    from manipred.lightning_cli import run_lightning
    from manipred.loggers import crossval_group, crossval_group_name, log_crossval_metrics

    folds = SequenceDataModule(**data).all_folds()
    if only:
        folds = [select_fold(folds, int(x) if str(x).lstrip("-").isdigit() else x) for x in only]
    out = Path(out)
    per_fold, seconds, all_preds = {}, {}, []
    todo = [(f.name, out / "folds" / safe_filename(f.name)) for f in folds]
    todo = [(name, fdir) for name, fdir in todo if not (fdir / "fold.done").is_file()]
    t_lock, per, group = time.perf_counter(), 0.0, crossval_group_name(out)
    if todo and lockstep is not False:
        from manipred.lockstep_cv import pretrain

        if pretrain(argv, todo, lockstep):
            per = (time.perf_counter() - t_lock) / len(todo)  # the shared training, split evenly over its folds
    for i, fold in enumerate(folds, 1):
        fdir = out / "folds" / safe_filename(fold.name)
        done = fdir / "fold.done"
        if done.is_file():
            print(f"[{i}/{len(folds)}] {fold.name}: done before, skipped")
        else:
            weights = fdir / "lockstep.pt"
            extra = [f"--lockstep_weights={weights}"] if per and weights.is_file() else []
            print(f"[{i}/{len(folds)}] {fold.name}: {'tune + test (trained in lockstep)' if extra else 'fit + test'}")
            t0 = time.perf_counter()
            with crossval_group(group):
                run_lightning(["fit", *argv, f"--data.fold={fold.name}", f"--trainer.default_root_dir={fdir}",
                               *extra])
            write_json(done, {"fold": fold.name, "seconds": round(time.perf_counter() - t0 + per, 1)})
            weights.unlink(missing_ok=True)
        per_fold[fold.name] = json.loads((fdir / "metrics.json").read_text())
        seconds[fold.name] = _fold_seconds(done)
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
    first = out / "folds" / safe_filename(folds[0].name)
    cfgs = sorted(first.glob("lightning_logs/version_*/config.yaml"))
    if cfgs:
        shutil.copyfile(cfgs[-1], out / "config.yaml")
    config_text = (out / "config.yaml").read_text() if (out / "config.yaml").is_file() else None
    title = f"manipred crossval: {len(folds)} folds ({out.name})"
    write_text(out / "report.md", render_report(agg, title, config_text, plots))
    log_crossval_metrics(agg, out)
    from manipred.lightning_cli import summary_line

    print(summary_line(agg, out))
    return agg


def main(argv: list[str]) -> int:
    """Every fold of the config's split (leave-one-subject-out by default): fit + test, then aggregate.
    Everything but ``--out``/``--folds`` is ``fit``'s command line, parsed and checked by fit's own parser
    (every dotted override ``fit`` takes), once, before the first fold; ``--data.fold F`` means ``--folds [F]``."""
    from manipred.errors import ConfigError
    from manipred.lightning_cli import parse_config
    from manipred.registry import plain

    from manipred.parsing import parser

    p = parser("crossval", "Fit and test every fold of the config's split, then aggregate the metrics. Every other "
                            "option is fit's (--config, --trainer.max_epochs 5, --model.init_args.encoder.hidden 32, ...).")
    p.add_argument("--out", default=None, help="run directory (default: the config's trainer.default_root_dir)")
    p.add_argument("--folds", type=Optional[list[str]], default=None, help="only these folds (names or indices)")
    own, fit_args = _split_options(argv, ("--out", "--folds"))
    if any(a in ("-h", "--help") for a in fit_args):
        own, fit_args = [*own, "--help"], []
    a = p.parse_args(own)
    fold, fit_args = _split_options(fit_args, ("--data.fold",))
    if fold:  # crossval sets data.fold per fold: given on the command line it means "only this fold"
        if a.folds is not None:
            raise ConfigError("crossval: give --folds or --data.fold, not both")
        a.folds = [fold[-1].partition("=")[2] if "=" in fold[-1] else fold[-1]]
    cfg = parse_config(["fit", *fit_args])
    out = Path(a.out or cfg.trainer.get("default_root_dir") or "runs/crossval")
    run_crossval(argv=fit_args, data=plain(cfg.data), out=out, only=a.folds, lockstep=cfg.get("lockstep"),
                 plots=cfg.get("plots", True))
    return 0

def _split_options(argv: list[str], flags: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """(``flags`` with their values, everything else) of ``argv``."""
    own, rest, i = [], [], 0
    while i < len(argv):
        x = argv[i]
        if x in flags:
            own += argv[i:i + 2]
            i += 2
            continue
        (own if any(x.startswith(f + "=") for f in flags) else rest).append(x)
        i += 1
    return own, rest
