"""A fold's fit on weights crossval trained in lockstep (``manipred.lockstep_cv``) leaves what its own training
would have left: the trainer's epoch and step counters, the optimiser's Adam state, the per-epoch training
logs (``train/loss``, ``train/loss_HEAD``, ``train/acc_frame`` in metrics.csv / W&B, at the epochs and steps
Lightning logs them) and the ``ModelCheckpoint`` files of the last epoch. So ``model.ckpt`` says how long the
model trained, and resuming or fine-tuning it continues as from a round-by-round fit.
"""
from __future__ import annotations



def _count(tracker, n: int, completed: int | None = None) -> None:
    for name in ("ready", "started", "processed", "completed"):
        if hasattr(tracker, name):
            setattr(tracker, name, n)
    if completed is not None:
        tracker.completed = completed


def as_trained(trainer, module, state: dict) -> None:
    """After a fit that ran no epoch (``max_epochs`` 0) on ``state``'s final weights: the trainer and its
    optimiser as at the end of ``state["epochs"]`` epochs of ``state["batches"]`` steps each."""
    epochs, per_epoch = int(state["epochs"]), int(state["batches"])
    steps = epochs * per_epoch
    fit = trainer.fit_loop
    loop = fit.epoch_loop
    _count(loop.batch_progress.total, steps)
    _count(loop.batch_progress.current, per_epoch)
    loop.batch_progress.is_last_batch = steps > 0
    optim = loop.automatic_optimization.optim_progress.optimizer
    for tracker, n in ((optim.step.total, steps), (optim.step.current, per_epoch),
                       (optim.zero_grad.total, steps), (optim.zero_grad.current, per_epoch)):
        _count(tracker, n)
    loop._batches_that_stepped = steps

    if state.get("optimizer") and trainer.optimizers:
        trainer.optimizers[0].load_state_dict(state["optimizer"])

    for epoch, logs in enumerate(state.get("history") or []):
        for logger in trainer.loggers:
            logger.log_metrics({**logs, "epoch": epoch}, step=(epoch + 1) * per_epoch - 1)

    # as at the last epoch's end, where ModelCheckpoint saves (epoch counted as processed, not yet completed)
    _count(fit.epoch_progress.total, epochs, completed=max(epochs - 1, 0))
    _count(fit.epoch_progress.current, epochs, completed=max(epochs - 1, 0))
    if steps:
        for cb in trainer.checkpoint_callbacks:
            cb.on_train_epoch_end(trainer, module)
    fit.epoch_progress.total.completed = fit.epoch_progress.current.completed = epochs
