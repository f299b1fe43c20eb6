"""Default loggers: a CSV log always, and W&B offline unless the user asks otherwise (no network call
unless ``WANDB_MODE=online``). ``WANDB_MODE=disabled`` (or ``MANIPRED_WANDB=0``) leaves W&B out."""
from __future__ import annotations

import os
from pathlib import Path

from jsonargparse import Namespace


def wandb_mode() -> str:
    if os.environ.get("MANIPRED_WANDB") == "0":
        return "disabled"
    return os.environ.get("WANDB_MODE", "offline")


def default_logger_specs(run_dir: str | Path) -> list[Namespace]:
    """Logger specs for a run directory, as LightningCLI would parse them from YAML."""
    run_dir = str(run_dir)
    specs = [Namespace(class_path="lightning.pytorch.loggers.CSVLogger", init_args=Namespace(save_dir=run_dir))]
    mode = wandb_mode()
    if mode != "disabled":
        specs.append(Namespace(class_path="lightning.pytorch.loggers.WandbLogger", init_args=Namespace(
            save_dir=run_dir, project=os.environ.get("WANDB_PROJECT", "manipred"), name=Path(run_dir).name,
            offline=mode != "online")))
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
        if type(logger).__name__ == "WandbLogger":
            logger.finalize("success")
            import wandb

            if wandb.run is not None:
                wandb.finish()
