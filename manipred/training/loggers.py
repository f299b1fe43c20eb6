"""Default loggers: a CSV log always, and W&B offline (no network call unless ``WANDB_MODE=online`` or a
``wandb agent`` trial); ``WANDB_MODE=disabled`` or ``MANIPRED_WANDB=0`` leaves W&B out. W&B prints nothing
itself but one line saying where the run's files are.

A crossval is one W&B group named after its run directory: a run per fold and a ``crossval`` run with the
aggregate. Under ``wandb agent`` the aggregate goes into the agent's run and the folds log to CSV only, so the
sweep's metric is the mean over the folds, never the value of whichever fold finished last.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

from jsonargparse import Namespace
from lightning.pytorch.loggers import WandbLogger


def under_wandb_agent() -> bool:
    return bool(os.environ.get("WANDB_SWEEP_ID"))


def wandb_mode() -> str:
    if os.environ.get("MANIPRED_WANDB") == "0":
        return "disabled"
    return os.environ.get("WANDB_MODE") or ("online" if under_wandb_agent() else "offline")


_GROUP: ContextVar[str | None] = ContextVar("manipred_wandb_group", default=None)


@contextmanager
def crossval_group(name: str):
    """Inside: every default logger belongs to crossval ``name`` (a W&B group; under an agent, CSV only)."""
    token = _GROUP.set(name)
    try:
        yield
    finally:
        _GROUP.reset(token)


def _quiet_settings():
    import wandb

    return wandb.Settings(silent=True, show_info=False, show_warnings=False, console="off")


class QuietWandbLogger(WandbLogger):
    """Lightning's ``WandbLogger`` without console chatter (no deprecated ``anonymous`` setting; the run directory
    made before W&B looks for a git repository from it; W&B's own output off, ``finish_wandb`` prints one line)."""

    def __init__(self, *args, offline: bool = False, group: str | None = None, **kwargs) -> None:
        # The mode goes to wandb.init itself: Lightning's ``offline`` would set WANDB_MODE for the whole
        # process, and a later run in it (crossval, an agent trial) would inherit that.
        kwargs.setdefault("mode", "offline" if offline else "online")
        if group is not None:  # a crossval's fold (W&B's own argument; named so the config parser accepts it)
            kwargs["group"] = group
        super().__init__(*args, **kwargs)
        if self._wandb_init.get("anonymous") is None:
            self._wandb_init.pop("anonymous", None)
        self._wandb_init.setdefault("settings", _quiet_settings())
        if self._save_dir:
            Path(self._save_dir).mkdir(parents=True, exist_ok=True)


def default_logger_specs(run_dir: str | Path) -> list[Namespace]:
    """Logger specs for a run directory, as LightningCLI would parse them from YAML."""
    run_dir = str(run_dir)
    specs = [Namespace(class_path="lightning.pytorch.loggers.CSVLogger", init_args=Namespace(save_dir=run_dir))]
    mode, group = wandb_mode(), _GROUP.get()
    if mode == "disabled" or (group is not None and under_wandb_agent()):  # an agent's run is the crossval's
        return specs
    args = Namespace(save_dir=run_dir, project=_project(), name=Path(run_dir).name, offline=mode != "online")
    if group is not None:
        args.group = group
    elif under_wandb_agent():  # the agent made the run: log into it, under its name
        args.name = os.environ.get("WANDB_NAME")
        args.id = os.environ.get("WANDB_RUN_ID")
    specs.append(Namespace(class_path="manipred.training.loggers.QuietWandbLogger", init_args=args))
    return specs


def crossval_group_name(out: str | Path) -> str:
    """A crossval's W&B group: its run directory, relative to the working directory where it is inside it."""
    return str(_from_cwd(out))


def _from_cwd(path: str | Path) -> Path:
    path = Path(path).absolute()
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path


def _scalars(d: dict, prefix: str = "") -> dict[str, float]:
    """The numeric (not bool) top-level values of ``d`` as floats, keys prefixed."""
    return {prefix + k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _project() -> str:
    return os.environ.get("WANDB_PROJECT", "manipred")


def log_crossval_metrics(metrics: dict, out: str | Path) -> None:
    """A crossval's aggregate (the top-level scalars of its metrics.json, and ``folds/NAME/KEY`` per fold) as
    one W&B run: the agent's under ``wandb agent``, else run ``crossval`` in the folds' group."""
    mode = wandb_mode()
    if mode == "disabled":
        return
    import wandb

    out = Path(out)
    flat = _scalars(metrics)
    for fold, scalars in (metrics.get("folds") or {}).items():
        flat.update(_scalars(scalars, f"folds/{fold}/"))
    kw = dict(project=_project(), dir=str(out), mode="online" if mode == "online" else "offline",
              job_type="crossval", settings=_quiet_settings())
    if under_wandb_agent():
        kw.update(id=os.environ.get("WANDB_RUN_ID"), name=os.environ.get("WANDB_NAME"))
    else:
        kw.update(name="crossval", group=crossval_group_name(out))
    run = wandb.init(**kw)
    try:
        run.log(flat)
    finally:
        _finish(run)


def log_final_metrics(trainer, metrics: dict, step: int | None = None) -> None:
    """The scalar top-level metrics, under the same names as in metrics.json, to every logger (at ``step``, by
    default the trainer's); then close the W&B run so the next run in this process (crossval, sweeps) gets its own."""
    flat = _scalars(metrics)
    for logger in trainer.loggers:
        logger.log_metrics(flat, step=trainer.global_step if step is None else step)
        logger.save()
    finish_wandb(trainer)


def finish_wandb(trainer) -> None:
    for logger in trainer.loggers:
        if isinstance(logger, WandbLogger):
            logger.finalize("success")
            import wandb

            if wandb.run is not None:
                _finish(wandb.run)


def _finish(run) -> None:
    """Close the W&B run, then say where its files are."""
    import wandb

    line = sync_line(run)
    wandb.finish()
    if line:
        print(line)


def sync_line(run) -> str:
    """One line: where an offline run's files are and how to upload them, or the online run's address."""
    if run.settings.mode == "offline" or getattr(run, "offline", False):
        folder = _from_cwd(Path(run.dir).parent)  # RUN/wandb/offline-run-*/files -> the folder `wandb sync` takes
        return f"W&B: offline run saved; upload it with: wandb sync {folder}"
    url = getattr(run, "url", None)
    return f"W&B: logged to {url}" if url else ""
