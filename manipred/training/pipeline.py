"""The one training pipeline: a run is a plan of models (per fold still to do: the final model and, when the
decision rule has something to tune, ``tuning.k_inner`` inner models); the plan is trained once, in lockstep
when every model supports it, else one Lightning fit each; then each fold is tuned on its inner models'
out-of-fold predictions, checkpointed, tested and written, and marked ``fold.done`` (never redone).

``fit`` is a plan of one fold, ``crossval`` of many: the same code. A model's result depends on its config,
data and seed only, not on the engine's neighbours.
"""
from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import lightning as L
import torch

from manipred.core.contract import DONE, save_predictions, seed_dir
from manipred.core.errors import ConfigError
from manipred.core.io import atomic_path, write_json
from manipred.core.registry import plain
from manipred.decision import UNTUNED_FALLBACK, build
from manipred.decision import tuning as tuning_mod
from manipred.models.curve import still_rising
from manipred.models.module import check_force_stage_spec
from manipred.training import inner_cv, lockstep
from manipred.training.aggregate import aggregate_runs
from manipred.training.lightning_cli import (detached_copy, instantiate, parse_config, run_lightning, seed_of,
                                             summary_line, tuning_settings, write_run)
from manipred.training.loggers import crossval_group
from manipred.training.parsing import split_options

NOTHING_TO_TUNE, NO_ACTION_HEAD = "nothing to tune", "no action head"  # why no inner models (inner_plan)


@dataclass
class Fold:
    """One fold of the plan: where it writes, what built it, and its models."""

    name: str | None
    dir: Path
    seed: int | None
    cli: object  # a ManipredCLI, built and not run
    final: lockstep.Job
    inner: list[tuple[lockstep.Job, list[dict]]] = field(default_factory=list)  # (job, its held-out items)
    tuning: tuple | None = None  # (rule spec, TuningConfig, seed)
    resume: str | None = None  # a checkpoint the final model's Lightning fit continues from
    lockstep_resume: str | None = None  # a lockstep checkpoint the final model continues from, in lockstep
    seconds: float = 0.0


def inner_plan(spec, tcfg, model, dm) -> str | None:
    """Why fit trains no inner models for the decision tuning (None: it trains ``tcfg.k_inner`` of them)."""
    rule = build(spec)
    if not rule.needs_tuning and tcfg.calibration == "none":
        return NOTHING_TO_TUNE
    if "action" not in (getattr(model, "heads_spec", None) or {"action": True}):
        return NO_ACTION_HEAD
    if len(dm.train_items) < tcfg.k_inner:
        return f"{len(dm.train_items)} training sequences < tuning.k_inner {tcfg.k_inner}"
    return None


def plan_fold(argv: list[str], name: str | None, fdir: Path, resume: str | None = None,
              seed: int | None = None) -> Fold:
    """The fold's CLI objects and models, built (never trained): before any training of the plan starts."""
    fold_arg = [f"--data.fold={name}"] if name is not None else []
    seed_arg = [f"--seed_everything={seed}"] if seed is not None else []
    cli = instantiate([*argv, *fold_arg, *seed_arg, f"--trainer.default_root_dir={fdir}"])
    model, dm, trainer = cli.model, cli.datamodule, cli.trainer
    dm.prepare_data()
    dm.setup("fit")
    if hasattr(model, "check_data"):
        model.check_data(dm)
    untrained = detached_copy(model, trainer, dm)
    _build(model, dm)
    fold = Fold(name, fdir, seed, cli, lockstep.Job(model, dm.train_items, dm.seed, trainer.max_epochs, dm.batch_size,
                                              f"{name or 'fit'}: final"), resume=resume)
    if resume is not None:
        _continue_lockstep(fold, resume)
    spec, tcfg, seed = fold.tuning = tuning_settings(cli.config)
    if inner_plan(spec, tcfg, model, dm) is None:
        items = dm.train_items
        for i, (tr, te) in enumerate(inner_cv.inner_folds(items, tcfg.k_inner, seed)):
            m = detached_copy(untrained, trainer, dm)
            _build(m, dm)
            job = lockstep.Job(m, [items[j] for j in tr], dm.seed, tcfg.max_epochs or trainer.max_epochs,
                               dm.batch_size, f"{name or 'fit'}: inner {i}")
            fold.inner.append((job, [items[j] for j in te]))
    return fold


def _continue_lockstep(fold: Fold, path: str) -> None:
    """A checkpoint the lockstep engine wrote (no Lightning loop state) continues in lockstep, from its epoch,
    weights and optimiser state; one of Lightning's continues through Lightning's loop."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if "loops" in ckpt:
        return
    job = fold.final
    job.module.load_state_dict(ckpt["state_dict"])
    job.start_epoch = int(ckpt.get("epoch", 0))
    job.optimizer_state = (ckpt.get("optimizer_states") or [None])[0]
    fold.resume, fold.lockstep_resume = None, path


def _build(model, dm) -> None:
    if hasattr(model, "build") and getattr(model, "net", 1) is None:
        model.build(dm.dims)


def engine(folds: list[Fold], mode: bool | None) -> tuple[str, str]:
    """("lockstep" or "lightning", why): lockstep when every model of the plan supports it and it was not
    turned off; a checkpoint to continue from needs Lightning's loop."""
    if mode is False:
        if any(f.lockstep_resume for f in folds):
            raise ConfigError(f"--ckpt_path {folds[0].lockstep_resume}: trained in lockstep, it continues in lockstep "
                              f"(leave out --lockstep false)")
        return "lightning", "--lockstep false"
    for f in folds:
        if f.resume:
            return "lightning", f"continuing {f.resume}"
        reason = lockstep.why_not(f.final.module, f.cli.trainer, f.cli.datamodule)
        if reason:
            if any(g.lockstep_resume for g in folds):
                raise ConfigError(f"--ckpt_path {f.lockstep_resume or folds[0].lockstep_resume}: trained in lockstep, it "
                                  f"continues in lockstep, which this run cannot use ({reason})")
            return "lightning", reason
    return "lockstep", ""


def train(folds: list[Fold], kind: str) -> None:
    """Train every model of ``folds`` in place with the plan's engine. Lightning fits run fold by fold, each
    finished before the next (a process has one W&B run at a time); lockstep trains all the folds at once."""
    jobs = [j for f in folds for j in (f.final, *(job for job, _ in f.inner))]
    if kind == "lockstep":
        t0 = time.perf_counter()
        lockstep.train(jobs, progress=Progress([f.final for f in folds], t0))
        for f in folds:
            f.seconds = (time.perf_counter() - t0) / len(folds)
        return
    for f in folds:
        t0 = time.perf_counter()
        trainer = f.cli.trainer
        trainer.fit(f.final.module, datamodule=f.cli.datamodule, ckpt_path=f.resume)
        if trainer.interrupted:
            raise KeyboardInterrupt
        f.final.optimizer = trainer.optimizers[0] if trainer.optimizers else None
        for job, _ in f.inner:
            trainer = _inner_trainer(f.cli.trainer, job.epochs)
            trainer.fit(job.module, datamodule=inner_cv.InnerData(f.cli.datamodule, job.items, []))
        f.seconds = time.perf_counter() - t0


def _inner_trainer(outer, epochs: int | None = None) -> L.Trainer:
    return L.Trainer(max_epochs=epochs or outer.max_epochs, accelerator=type(outer.accelerator)(), devices=1,
                     precision=outer.precision, gradient_clip_val=outer.gradient_clip_val,
                     deterministic=torch.are_deterministic_algorithms_enabled(), logger=False,
                     enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                     num_sanity_val_steps=0, limit_val_batches=0)


def _log_history(f: Fold) -> None:
    """A lockstep model's per-epoch training means into its fold's loggers, at the steps Lightning logs them."""
    for epoch, logs in enumerate(f.final.history, f.final.start_epoch):
        for logger in f.cli.trainer.loggers:
            logger.log_metrics({**logs, "epoch": epoch}, step=(epoch + 1) * f.final.batches - 1)


def save_checkpoint(f: Fold, kind: str, path: Path) -> None:
    """model.ckpt, in Lightning's checkpoint format whichever engine trained it: ``load_from_checkpoint``,
    ``test``, ``stream``, ``export`` and ``fit --ckpt_path`` (continued training) read it."""
    module, trainer = f.final.module, f.cli.trainer
    if kind == "lightning":
        trainer.save_checkpoint(path, weights_only=False)
        return
    ckpt = {"epoch": f.final.epochs, "global_step": f.final.epochs * f.final.batches,
            "pytorch-lightning_version": L.__version__, "state_dict": module.state_dict(), "lr_schedulers": [],
            "optimizer_states": [f.final.optimizer.state_dict()] if f.final.optimizer else []}
    for obj in (module, f.cli.datamodule):  # the hyperparameters, under the keys Lightning reads them from
        if obj is not None and obj.hparams:
            ckpt[obj.CHECKPOINT_HYPER_PARAMS_KEY] = dict(obj.hparams)
            if getattr(obj, "_hparams_name", None):
                ckpt[obj.CHECKPOINT_HYPER_PARAMS_NAME] = obj._hparams_name
    module.on_save_checkpoint(ckpt)
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)


def tune(f: Fold) -> tuple[dict, list]:
    """(the decision record stored in the checkpoint, the out-of-fold predictions it was tuned on)."""
    spec, tcfg, _ = f.tuning
    rule = build(spec)
    why = inner_plan(spec, tcfg, f.final.module, f.cli.datamodule)
    if why == NOTHING_TO_TUNE:
        return {"rule": rule.spec(), "tuning": None}, []
    if why is not None:
        if why == NO_ACTION_HEAD:
            return {"rule": build(UNTUNED_FALLBACK).spec(), "tuning": None}, []
        print(f"decision: {why}: not tuned, using the stable rule (k=5, threshold=0.5)")
        return {"rule": build(UNTUNED_FALLBACK).spec(), "tuning": {"skipped": why}}, []
    n = len(f.final.items)
    print(f"decision: tuning {rule.name} on out-of-fold predictions of {tcfg.k_inner} inner models "
          f"({n} training sequences)")
    preds = []
    for job, held_out in f.inner:
        trainer = _inner_trainer(f.cli.trainer)
        trainer.test(job.module, datamodule=inner_cv.InnerData(f.cli.datamodule, job.items, held_out), verbose=False)
        preds += list(job.module.test_predictions)
    tuned, info = tuning_mod.tune(rule, preds, tcfg)
    s = info["on_tuning_data"]
    print(f"decision: {tuned.name} k={tuned.k} threshold={tuned.threshold:.4g} min_frames={tuned.min_frames} "
          f"temperature={tuned.temperature:.4g} (training out-of-fold: acc {s['acc']:.3f}, earliness "
          f"{s['earliness']:.3f}, hm {s['hm']:.3f})")
    return {"rule": tuned.spec(), "tuning": info}, preds


def finish(f: Fold, kind: str) -> dict:
    """Tune, checkpoint, test and write one trained fold; then mark it done."""
    t0 = time.perf_counter()
    model, trainer, dm = f.final.module, f.cli.trainer, f.cli.datamodule
    if kind == "lockstep":  # what a Lightning fit logs and warns of at its end
        _log_history(f)
        msg = still_rising(f.final.history)
        if msg:
            print(f"warning: {msg}", file=sys.stderr)
    record, oof = tune(f)
    model.manipred_decision = record
    if oof and trainer.is_global_zero:  # what the rule was tuned on (training fold only), for re-tuning
        save_predictions(oof, f.dir / "tuning_predictions.npz")
    save_checkpoint(f, kind, f.dir / "model.ckpt")
    trainer.test(model, datamodule=dm, verbose=False)
    for p in model.test_predictions:  # the (fold, seed) unit each prediction belongs to, for intervals
        p.meta = {**(p.meta or {}), "fold": f.name or dm.fold_name, "seed": seed_of(f.cli.config)}
    steps = f.final.epochs * f.final.batches if kind == "lockstep" else trainer.global_step
    metrics = write_run(f.cli, model, "fit", step=steps)
    print(summary_line(metrics, f.dir))
    write_json(f.dir / DONE, {"fold": f.name, "seconds": round(f.seconds + time.perf_counter() - t0, 1),
                              "engine": kind})
    return metrics


def fit(argv: list[str]) -> int:
    """``manipred fit``: train the config's training fold (final model and the decision tuning's inner
    models), tune, test on the held-out fold and write the results."""
    if any(a in ("-h", "--help") or a.startswith("--print_config") for a in argv):
        return run_lightning(["fit", *argv])
    cfg = parse_config(["fit", *argv])
    _, argv = split_options(argv, ("--ckpt_path",))
    out = Path(cfg.trainer.get("default_root_dir") or "runs/default")
    resume = cfg.get("ckpt_path")
    last = out / "checkpoints" / "last.ckpt"
    if resume is None and last.is_file() and not (out / "metrics.json").is_file():
        print(f"resuming the unfinished fit from {last}")
        resume = str(last)
    todo = units(cfg, [(None, out)])
    for _, _, d in todo:
        (d / DONE).unlink(missing_ok=True)  # fit always trains (crossval keeps its folds' markers)
    run(argv, todo, cfg, resume=resume)
    if len(todo) > 1:
        aggregate_runs(out, todo, cfg, f"manipred fit: {len(todo)} seeds ({out.name})")
    return 0


def train_force_stage(cfg) -> None:
    """V+F: if the force stage's checkpoint (``model.init_args.force_stage.ckpt``) does not exist, ``fit`` its
    ``config`` with the run directory at the checkpoint's folder, before the action model is built."""
    init = cfg.model.get("init_args") if hasattr(cfg.model, "get") else None
    spec = plain(init.get("force_stage")) if init is not None and init.get("force_stage") is not None else None
    if spec is None:
        return
    check_force_stage_spec(spec)
    ckpt = Path(spec["ckpt"])
    if ckpt.is_file():
        return
    stage_cfg = spec.get("config")
    if not stage_cfg:
        raise ConfigError(f"model.init_args.force_stage.ckpt {ckpt} does not exist and no config to train it was given")
    print(f"V+F: training the force stage ({stage_cfg}) into {ckpt.parent}")
    fit(["--config", str(stage_cfg), f"--trainer.default_root_dir={ckpt.parent}"])
    if not ckpt.is_file():
        raise ConfigError(f"model.init_args.force_stage: training {stage_cfg} did not produce {ckpt} (name it model.ckpt)")


def units(cfg, folds: list[tuple[str | None, Path]]) -> list[tuple[str | None, int | None, Path]]:
    """(fold, seed, run dir) of every model to report: each fold once per seed of ``--seeds N`` (seeds
    ``seed_everything``, +1, ...). One seed keeps the folds' own run directories."""
    n = cfg.get("seeds")
    n = 1 if n is None else n
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"seeds: {n!r}: expected a whole number >= 1")
    if n == 1:
        return [(name, None, d) for name, d in folds]
    base = seed_of(cfg)
    return [(name, base + k, seed_dir(d, base + k)) for k in range(n) for name, d in folds]


def run(argv: list[str], folds: list[tuple[str | None, int | None, Path]], cfg, resume: str | None = None,
        group: str | None = None) -> str | None:
    """Plan, train and finish the units ``(fold, seed, run dir)`` without ``fold.done`` (``cfg``: fit's parsed
    config of ``argv``); the engine used (None: nothing to do)."""
    todo = [(name, seed, d) for name, seed, d in folds if not (d / DONE).is_file()]
    if not todo:
        return None
    train_force_stage(cfg)
    mode = cfg.get("lockstep")
    with crossval_group(group) if group else contextlib.nullcontext():
        plan = [plan_fold(argv, name, d, resume, seed) for name, seed, d in todo]
        kind, why = engine(plan, mode)
        n = sum(1 + len(f.inner) for f in plan)
        n_folds, n_seeds = len({f.name for f in plan}), len({f.seed for f in plan})
        where = f"{n_folds} fold{'s' * (n_folds != 1)}" + (f" × {n_seeds} seeds" if n_seeds > 1 else "")
        where += ": final + inner tuning models" if any(f.inner for f in plan) else f": final model{'s' * (n != 1)}"
        models = f"{n} model{'s' * (n != 1)}"
        print(f"training: {models} in lockstep ({where})" if kind == "lockstep" else
              f"training: {models}, one Lightning fit each ({where}; not in lockstep: {why})", flush=True)
        batches = [plan] if kind == "lockstep" else [[f] for f in plan]
        for group_of_folds in batches:
            train(group_of_folds, kind)
            for f in group_of_folds:
                if len(plan) > 1:
                    seed = f" seed {f.seed}" if f.seed is not None else ""
                    print(f"[{plan.index(f) + 1}/{len(plan)}] {f.name or 'fit'}{seed}: tune + test")
                finish(f, kind)
    return kind


class Progress:
    """One line per tenth of the model-steps after the first 5 s: the share done, the time so far and an
    estimate of the rest, and the final models' mean training loss at the last epoch they have all finished."""

    def __init__(self, finals: list, t0: float, parts: int = 10) -> None:
        self.finals, self.t0, self.parts, self.next = finals, t0, parts, 1

    def __call__(self, done: int, total: int) -> None:
        if done * self.parts < self.next * total or done >= total:
            return
        while self.next * total <= done * self.parts:
            self.next += 1
        spent = time.perf_counter() - self.t0
        if spent < 5:
            return
        epoch = min(len(j.history) for j in self.finals)
        loss = (f"; final models' mean train/loss {sum(j.history[epoch - 1]['train/loss'] for j in self.finals) / len(self.finals):.4f}"
                f" at epoch {epoch}/{self.finals[0].epochs}") if epoch else ""
        print(f"lockstep: {done / total:.0%} of {total} model-steps in {_clock(spent)}, about "
              f"{_clock(spent * (total - done) / done)} left{loss}", flush=True)


def _clock(s: float) -> str:
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.0f} min"
