"""Example plugin: a causal running-mean encoder, registered as encoder 'running_mean'.

Load it with ``manipred fit --config ... --plugins plugins/`` (or ``plugins: [plugins/]`` in the YAML),
then use ``model.init_args.encoder: {name: running_mean, hidden: 32}``.
"""
import torch
from torch import nn

from manipred.models.encoders import Encoder
from manipred.core.registry import register


@register("encoder", "running_mean")
class RunningMeanEncoder(Encoder):
    """Projection then the causal running mean of frames 0..t (a tiny example plugin)."""

    def __init__(self, input_dim: int, hidden: int = 32) -> None:
        super().__init__()
        self.proj = nn.Linear(input_dim, hidden)
        self.out_dim = hidden

    def forward(self, x, lengths=None):
        z = torch.tanh(self.proj(x))
        steps = torch.arange(1, x.shape[1] + 1, device=x.device, dtype=z.dtype)[None, :, None]
        return z.cumsum(1) / steps

    def initial_state(self, batch, device=None):
        return (torch.zeros(batch, self.out_dim, device=device), torch.zeros(batch, 1, device=device))

    def step(self, x, state):
        total, count = state[0] + torch.tanh(self.proj(x)), state[1] + 1
        return total / count, (total, count)
