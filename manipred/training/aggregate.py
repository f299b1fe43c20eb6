"""What a run with several (fold, seed) units writes at its top: the mean over the units' own results."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from manipred.core.contract import DONE, load_predictions
from manipred.evaluation.folds import aggregate
from manipred.evaluation.results import write_outputs
from manipred.evaluation.stats import crossval_ci95, seed_summary
from manipred.training.lightning_cli import summary_line
from manipred.training.loggers import log_crossval_metrics

SCALARS = ("acc_frame", "acc_video", "acc_video_macro", "auc_observed", "earliness", "hm", "force_mae", "force_rmse")


def _fold_seconds(done: Path) -> float | None:
    """Wall time of a fold's training share + tuning + test, as recorded in its ``fold.done``."""
    try:
        return json.loads(done.read_text()).get("seconds")
    except (ValueError, AttributeError):
        return None


def aggregate_runs(out: Path, todo: list, cfg, title: str) -> dict:
    """OUT's results over the finished (fold, seed) run directories ``todo``: the mean over them (with several
    seeds also the mean over seeds), with ``ci95`` from a bootstrap over the units and their sequences."""
    per_unit, rows, all_preds = {}, {}, []
    for name, seed, d in todo:
        m = json.loads((d / "metrics.json").read_text())
        preds = load_predictions(d / "predictions.npz")
        meta = preds[0].meta if preds else {}
        name = name or meta.get("fold", "fit")
        per_unit[(name, int(meta.get("seed", seed or 0)))] = m  # the key the predictions' units carry
        rows[name if seed is None else f"{name} seed={seed}"] = {
            **{k: m.get(k) for k in SCALARS if k in m}, "seconds": _fold_seconds(d / DONE)}
        all_preds += preds
    agg = aggregate(list(per_unit.values()))
    if len({s for _, s in per_unit}) > 1:
        agg.update(seed_summary(per_unit))
    agg["folds"] = rows
    agg.update(crossval_ci95(agg, all_preds, per_unit))
    cfgs = sorted(todo[0][2].glob("lightning_logs/version_*/config.yaml"))
    if cfgs:
        shutil.copyfile(cfgs[-1], out / "config.yaml")
    config_text = (out / "config.yaml").read_text() if (out / "config.yaml").is_file() else None
    write_outputs(all_preds, agg, out, title, config_text, cfg.get("plots", True))
    log_crossval_metrics(agg, out)
    print(summary_line(agg, out))
    return agg
