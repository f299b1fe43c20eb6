"""Lightning strategy tweaks the CLI applies: DDP for modules without trainable parameters.

``DistributedDataParallel`` refuses a module with no parameter that requires a gradient ("DistributedDataParallel
is not needed when ..."), which is what a classical baseline (``BaselineModule``: SVM, HMM) is. There is nothing
to reduce, so ``ParameterFreeDDPStrategy`` skips the wrapper for such a module and only synchronises its buffers
from rank 0, exactly what Lightning's own ``DDPStrategy`` does outside fitting; processes, samplers and
collectives are Lightning's. A module with trainable parameters is wrapped as usual, so for the networks the
strategy is Lightning's ``ddp``. ``manipred fit --trainer.strategy ddp`` selects it (see ``lightning_cli``).
"""
from __future__ import annotations

from lightning.pytorch.overrides.distributed import _sync_module_states
from lightning.pytorch.strategies import DDPStrategy


def has_trainable_parameters(module) -> bool:
    return any(p.requires_grad for p in module.parameters())


class ParameterFreeDDPStrategy(DDPStrategy):
    """Lightning's ``ddp``, without the ``DistributedDataParallel`` wrapper for a module that has nothing to train."""

    def configure_ddp(self) -> None:
        if has_trainable_parameters(self.model):
            super().configure_ddp()
        else:  # no gradients to all-reduce: the bare module, buffers copied from rank 0
            _sync_module_states(self.model)
