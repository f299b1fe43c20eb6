"""Causal temporal encoders: features B×T×D -> hidden B×T×H; the output at frame t depends on frames <= t.

Each encoder also supports streaming: ``step(x_t, state) -> (h_t, state)`` with ``initial_state(batch)``, and may
take values from the training data in ``fit_data`` (run once before each fit).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from manipred.models import recurrence
from manipred.registry import register


class Encoder(nn.Module):
    """Base: ``forward(x, lengths)`` over a padded batch; ``step`` for one frame at a time."""

    out_dim: int

    def fit_data(self, sequences: list[torch.Tensor]) -> None:
        """Set whatever the encoder takes from the training data (buffers, so checkpoints keep them), once before
        training; ``sequences``: the training split's inputs, each T×D as the encoder sees them. Trained
        weights need nothing here: the base class does nothing."""

    def initial_state(self, batch: int, device: torch.device | None = None) -> tuple[torch.Tensor, ...]:
        raise NotImplementedError

    def step(self, x: torch.Tensor, state: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """x: B×D one frame -> (B×H, new state)."""
        raise NotImplementedError


class _Recurrent(Encoder):
    cell: type[nn.RNNBase]

    def __init__(self, input_dim: int, hidden: int = 64, proj: int | None = 64, layers: int = 1,
                 dropout: float = 0.0) -> None:
        super().__init__()
        # The paper: "We first learn a linear projection to map the 4096 input features to the 64 dimensions".
        self.proj = nn.Linear(input_dim, proj) if proj else nn.Identity()
        self.drop = nn.Dropout(dropout)
        self.rnn = self.cell(proj or input_dim, hidden, num_layers=layers, batch_first=True,
                             dropout=dropout if layers > 1 else 0.0)
        self.out_dim = hidden
        self.layers = layers
        self.hidden = hidden

    def forward(self, x: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        # Padding sits after each sequence's end, so frames <= t of a sequence never see padding:
        # a plain batch_first pass is causal and equals the packed pass on every valid frame.
        return self.rnn(self.drop(self.proj(x)))[0]

    def step(self, x, state):
        out, new = self.rnn(self.proj(x).unsqueeze(1), state if len(state) > 1 else state[0])
        return out[:, 0], (new if isinstance(new, tuple) else (new,))


@register("encoder", "lstm")
class LSTMEncoder(_Recurrent):
    """Linear projection D->proj then an LSTM (the paper: proj 64, 1 layer, hidden 64 actions / 128 forces)."""

    cell = nn.LSTM

    def initial_state(self, batch, device=None):
        z = torch.zeros(self.layers, batch, self.hidden, device=device)
        return (z, z.clone())


@register("encoder", "gru")
class GRUEncoder(_Recurrent):
    """Linear projection D->proj then a GRU.

    Training on the CPU in fp32 (one layer) runs the recurrence through the compiled kernel of lockstep
    (``recurrence.gru`` with one model: the same math as ``nn.GRU``, tested equal within float rounding), because
    PyTorch's CPU GRU backward is slow: forward + backward of 10 sequences × 100 frames, hidden 64, took 18.7 ms
    in ``nn.GRU`` and 3.7 ms in the kernel (``python benchmarks/loso_speed.py --recurrence 20``). Inference, export,
    other devices and dtypes use ``nn.GRU``."""

    cell = nn.GRU

    def forward(self, x: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        z = self.drop(self.proj(x))
        r = self.rnn
        if (self.layers == 1 and self.training and torch.is_grad_enabled() and not torch.jit.is_tracing()
                and not torch.onnx.is_in_onnx_export() and recurrence.compiled(z) is not None):
            gi = F.linear(z, r.weight_ih_l0, r.bias_ih_l0)
            return recurrence.gru(gi[None], r.weight_hh_l0[None], r.bias_hh_l0[None])[0]
        return r(z)[0]

    def initial_state(self, batch, device=None):
        return (torch.zeros(self.layers, batch, self.hidden, device=device),)


@register("encoder", "tcn")
class TCNEncoder(Encoder):
    """Causal temporal convolution (dilated, left-padded) over the projected features; streaming via a frame buffer."""

    def __init__(self, input_dim: int, hidden: int = 64, proj: int | None = 64, kernel: int = 3,
                 levels: int = 4, dropout: float = 0.1) -> None:
        super().__init__()
        self.proj = nn.Linear(input_dim, proj) if proj else nn.Identity()
        d_in = proj or input_dim
        self.kernel, self.dilations = kernel, [2 ** i for i in range(levels)]
        self.convs = nn.ModuleList()
        for i, dil in enumerate(self.dilations):
            self.convs.append(nn.Conv1d(d_in if i == 0 else hidden, hidden, kernel, dilation=dil))
        self.res = nn.Linear(d_in, hidden) if d_in != hidden else nn.Identity()
        self.drop = nn.Dropout(dropout)
        self.out_dim = hidden
        self.receptive = 1 + sum((kernel - 1) * d for d in self.dilations)
        self._d_in = d_in

    def _convs(self, z: torch.Tensor) -> torch.Tensor:  # z: B×C×T, left-padded so output t sees <= t
        for i, conv in enumerate(self.convs):
            pad = (self.kernel - 1) * self.dilations[i]
            y = torch.relu(conv(nn.functional.pad(z, (pad, 0))))
            z = self.drop(y) + (z if i > 0 else 0)
        return z

    def forward(self, x, lengths=None):
        p = self.proj(x)
        return self._convs(p.transpose(1, 2)).transpose(1, 2) + self.res(p)

    def initial_state(self, batch, device=None):
        return (torch.zeros(batch, self._d_in, 0, device=device),)

    def step(self, x, state):
        p = self.proj(x)
        buf = torch.cat([state[0], p.unsqueeze(2)], dim=2)[:, :, -self.receptive:]
        h = self._convs(buf)[:, :, -1] + self.res(p)
        return h, (buf,)
