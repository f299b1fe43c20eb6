"""Default loggers: a CSV log always, and W&B offline unless the user asks otherwise (no network call
unless ``WANDB_MODE=online``, or a ``wandb agent`` trial). ``WANDB_MODE=disabled`` (or ``MANIPRED_WANDB=0``)
leaves W&B out.

W&B is quiet: its own console output (banner, run history, summary, git and deprecation notices) is
silenced, and one line says where the run's files are and how to upload them. Under ``wandb agent``
(``WANDB_SWEEP_ID`` set) a trial logs online into the agent's run (``WANDB_RUN_ID``), so the sweep
controller receives the metric.
"""
from __future__ import annotations

import os
from pathlib import Path

from jsonargparse import Namespace
from lightning.pytorch.loggers import WandbLogger


def under_wandb_agent() -> bool:
    return bool(os.environ.get("WANDB_SWEEP_ID"))


def wandb_mode() -> str:
    if os.environ.get("MANIPRED_WANDB") == "0":
        return "disabled"
    return os.environ.get("WANDB_MODE") or ("online" if under_wandb_agent() else "offline")


class QuietWandbLogger(WandbLogger):
    """Lightning's ``WandbLogger`` without console chatter: no deprecated ``anonymous`` setting is passed,
    the run directory exists before W&B looks for a git repository from it, and W&B prints nothing itself
    (``finish_wandb`` prints the one line that matters)."""

    def __init__(self, *args, offline: bool = False, **kwargs) -> None:
        import wandb

        # The mode goes to wandb.init itself: Lightning's ``offline`` would set WANDB_MODE for the whole
        # process, and a later run in it (crossval, an agent trial) would inherit that.
        kwargs.setdefault("mode", "offline" if offline else "online")
        super().__init__(*args, **kwargs)
        if self._wandb_init.get("anonymous") is None:
            self._wandb_init.pop("anonymous", None)
        self._wandb_init.setdefault("settings", wandb.Settings(silent=True, show_info=False, show_warnings=False,
                                                               console="off"))
        if self._save_dir:
            Path(self._save_dir).mkdir(parents=True, exist_ok=True)


def default_logger_specs(run_dir: str | Path) -> list[Namespace]:
    """Logger specs for a run directory, as LightningCLI would parse them from YAML."""
    run_dir = str(run_dir)
    specs = [Namespace(class_path="lightning.pytorch.loggers.CSVLogger", init_args=Namespace(save_dir=run_dir))]
    mode = wandb_mode()
    if mode != "disabled":
        args = Namespace(save_dir=run_dir, project=os.environ.get("WANDB_PROJECT", "manipred"),
                         name=Path(run_dir).name, offline=mode != "online")
        if under_wandb_agent():  # the agent made the run: log into it, under its name
            args.name = os.environ.get("WANDB_NAME")
            args.id = os.environ.get("WANDB_RUN_ID")
        specs.append(Namespace(class_path="manipred.loggers.QuietWandbLogger", init_args=args))
    return specs


def log_final_metrics(trainer, metrics: dict) -> None:
    """The scalar top-level metrics, under the same names as in metrics.json, to every logger; then close
    the W&B run so the next run in this process (crossval, sweeps) gets its own."""
    flat = {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    for logger in trainer.loggers:
        logger.log_metrics(flat, step=trainer.global_step)
        logger.save()
    finish_wandb(trainer)


def finish_wandb(trainer) -> None:
    for logger in trainer.loggers:
        if isinstance(logger, WandbLogger):
            logger.finalize("success")
            import wandb

            run = wandb.run
            if run is not None:
                line = sync_line(run)
                wandb.finish()
                if line:
                    print(line)


def sync_line(run) -> str:
    """One line: where an offline run's files are and how to upload them, or the online run's address."""
    if run.settings.mode == "offline" or getattr(run, "offline", False):
        folder = Path(run.dir).parent  # RUN/wandb/offline-run-*/files -> the folder `wandb sync` takes
        try:
            folder = folder.relative_to(Path.cwd())
        except ValueError:
            pass
        return f"W&B: offline run saved; upload it with: wandb sync {folder}"
    url = getattr(run, "url", None)
    return f"W&B: logged to {url}" if url else ""
