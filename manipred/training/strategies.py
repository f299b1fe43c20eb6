"""``ParameterFreeDDPStrategy`` (``--trainer.strategy ddp``): Lightning's ``ddp``, except that a module with no
trainable parameter (a classical baseline), which ``DistributedDataParallel`` refuses, is not wrapped: only its
buffers are synchronised from rank 0, as ``DDPStrategy`` does outside fitting.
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
