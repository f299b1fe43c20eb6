"""Crossval's fast path: every fold's final model and its inner tuning models trained in lockstep, at once.

``pretrain`` builds, for each fold still to do, exactly what ``manipred fit`` would build (the same CLI, config,
seed and data module), adds the inner models the decision tuning would train (same inner folds, same epochs),
trains them all with ``manipred.models.lockstep.train`` and writes ``FOLD/lockstep.pt`` (atomically) per fold.
The per-fold ``fit`` then loads it (``--lockstep_weights``), trains nothing, and runs the usual pipeline:
decision tuning on the inner models' out-of-fold predictions, model.ckpt, the test, results and ``fold.done``.

Killed while the lockstep models train: nothing of it is kept; the next run trains the folds without
``fold.done`` again (every model's result depends on its seed and data only, so it is the same up to float
rounding: the models trained together share each step's padded length and the threads' split of the work,
which can order some sums differently; on SynthMAD at 100 epochs, 5 models in lockstep instead of 20 (no inner
models) moved the folds' video accuracy by up to 7 points, and their mean by 1.8, as between lockstep and
round by round: float noise grown over the epochs, ``benchmarks/RESULTS.md``). Killed
after: the folds with ``lockstep.pt`` (written for the same arguments) are not trained again, only fitted
from it. ``lockstep.pt`` is removed once the fold is done, so a finished fold looks exactly as before.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import torch

from manipred.io import atomic_path

from manipred.models.lockstep import FORMAT, read_weights

WEIGHTS = "lockstep.pt"


def _valid(path: Path, argv: list[str]) -> bool:
    try:
        return read_weights(path).get("argv") == list(argv)
    except Exception:
        return False


def _inner_plan(cli, model, dm) -> tuple[list, int] | None:
    """The inner folds (and their epochs) fit's decision tuning will train, or None when it trains none."""
    from manipred.decision import build
    from manipred.inner_cv import inner_folds
    from manipred.lightning_cli import tuning_settings

    spec, tcfg, seed = tuning_settings(cli.config)
    rule = build(spec)
    if not rule.needs_tuning and tcfg.calibration == "none":
        return None
    if "action" not in (model.heads_spec or {}) or len(dm.train_items) < tcfg.k_inner:
        return None
    return inner_folds(dm.train_items, tcfg.k_inner, seed), tcfg.max_epochs or cli.trainer.max_epochs


def pretrain(argv: list[str], todo: list[tuple[str, Path]], mode: bool | None) -> bool:
    """Train the folds ``todo`` ((name, run dir)) in lockstep and write their ``lockstep.pt``. False (nothing
    trained) when the model cannot train in lockstep: the folds then train round by round, as before (said
    when ``mode`` is True, i.e. ``--lockstep true`` asked for it; silent by default)."""
    from manipred.lightning_cli import instantiate
    from manipred.models import lockstep

    todo = [(name, fdir) for name, fdir in todo if not _valid(fdir / WEIGHTS, argv)]
    if not todo:
        return True
    folds, jobs = [], []
    for name, fdir in todo:
        cli = instantiate([*argv, f"--data.fold={name}", f"--trainer.default_root_dir={fdir}", "--trainer.logger=false"])
        model, dm, trainer = cli.model, cli.datamodule, cli.trainer
        if not hasattr(model, "build") or not hasattr(model, "lockstep_reason"):
            return _no(mode, f"{type(model).__name__} declares no lockstep training")
        dm.prepare_data()
        dm.setup("fit")
        # a copy without the trainer and data (a deep copy of the data module would read every feature file)
        untrained = copy.deepcopy(model, {id(x): None for x in (trainer, *trainer.loggers, dm)})
        model.build(dm.dims)
        reason = lockstep.why_not(model, trainer, dm)
        if reason:
            return _no(mode, reason)
        fold_jobs = [lockstep.Job(model, dm.train_items, dm.seed, trainer.max_epochs, dm.batch_size, f"{name}: final")]
        plan = _inner_plan(cli, model, dm)
        inner_ids = None
        if plan is not None:
            splits, epochs = plan
            inner_ids = [[dm.train_items[j]["meta"]["seq_id"] for j in tr] for tr, _ in splits]
            for i, (tr, _) in enumerate(splits):
                m = copy.deepcopy(untrained)
                m.build(dm.dims)
                fold_jobs.append(lockstep.Job(m, [dm.train_items[j] for j in tr], dm.seed, epochs, dm.batch_size,
                                              f"{name}: inner {i}"))
        folds.append((fdir, [it["meta"]["seq_id"] for it in dm.train_items], fold_jobs, inner_ids))
        jobs += fold_jobs
    steps = sum(len(lockstep.schedule(j)) for j in jobs)
    print(f"lockstep: training {len(jobs)} models at once ({len(folds)} folds, final + inner tuning models; "
          f"{steps} model-steps)")
    t0 = time.perf_counter()
    lockstep.train(jobs, progress=Progress([f[2][0] for f in folds], t0))
    print(f"lockstep: trained in {time.perf_counter() - t0:.1f} s")
    for fdir, ids, fold_jobs, inner_ids in folds:
        final = fold_jobs[0]
        state = {"format": FORMAT, "argv": list(argv), "final_ids": ids,
                 "final": final.module.net.state_dict(),
                 # what its own fit would have logged and kept (manipred.lockstep_fit.as_trained)
                 "epochs": final.epochs, "batches": final.batches,
                 "history": final.history, "optimizer": final.optimizer.state_dict(),
                 "inner": [j.module.net.state_dict() for j in fold_jobs[1:]] if inner_ids is not None else None,
                 "inner_ids": inner_ids}
        with atomic_path(fdir / WEIGHTS) as tmp:
            torch.save(state, tmp)
    return True


class Progress:
    """One line per tenth of the model-steps after the first 5 s (the training is minutes long): the share done,
    the time so far and an estimate of the rest, and the final models' mean training loss at the last epoch
    they have all finished."""

    def __init__(self, finals: list, t0: float, parts: int = 10) -> None:
        self.finals, self.t0, self.parts, self.next = finals, t0, parts, 1  # next: the next line's tenth

    def __call__(self, done: int, total: int) -> None:
        if done * self.parts < self.next * total or done >= total:
            return
        while self.next * total <= done * self.parts:
            self.next += 1
        spent = time.perf_counter() - self.t0
        if spent < 5:  # a short training needs no report
            return
        epoch = min(len(j.history) for j in self.finals)  # every final model has finished it
        loss = (f"; final models' mean train/loss {sum(j.history[epoch - 1]['train/loss'] for j in self.finals) / len(self.finals):.4f}"
                f" at epoch {epoch}/{self.finals[0].epochs}") if epoch else ""
        print(f"lockstep: {done / total:.0%} of {total} model-steps in {_clock(spent)}, about "
              f"{_clock(spent * (total - done) / done)} left{loss}", flush=True)


def _clock(s: float) -> str:
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.0f} min"


def _no(mode: bool | None, reason: str) -> bool:
    if mode is True:
        print(f"crossval: lockstep not possible ({reason}): round by round")
    return False
