"""Causal temporal encoders: features B×T×D -> hidden B×T×H; the output at frame t depends on frames <= t.

Each encoder also supports streaming: ``step(x_t, state) -> (h_t, state)`` with ``initial_state(batch)``, and may
take values from the training data in ``fit_data`` (run once before each fit).
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from manipred.models import recurrence
from manipred.core.registry import register


class Encoder(nn.Module):
    """Base: ``forward(x, lengths)`` over a padded batch; ``step`` for one frame at a time.

    Capabilities an encoder declares (the training engine and export read them, never its class):
    ``lockstep_reason()`` (None: it trains in lockstep through ``stacked_forward``); ``export_state()`` and
    ``export_step`` (the ONNX export's fixed-shape streaming state; the default refuses in one line).
    """

    out_dim: int

    def fit_data(self, sequences: list[torch.Tensor]) -> None:
        """Set whatever the encoder takes from the training data (buffers, so checkpoints keep them), once before
        training; ``sequences``: the training split's inputs, each T×D as the encoder sees them. Trained
        weights need nothing here: the base class does nothing."""

    def export_state(self) -> list[tuple[str, tuple]]:
        """[(name, shape with 'B' for the batch)] of the exported step's state (zeros start a sequence)."""
        from manipred.core.errors import ConfigError

        raise ConfigError(f"ONNX export: encoder {type(self).__name__} declares no fixed-shape streaming state "
                          f"(export_state/export_step); lstm, gru and tcn do")

    def export_step(self, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """``step`` with the fixed-shape state of ``export_state`` (the same outputs)."""
        h, new = self.step(x, tuple(state))
        return h, list(new)

    def lockstep_reason(self) -> str | None:
        """Why this encoder cannot train in lockstep (None: it can)."""
        return f"encoder {type(self).__name__} has no stacked_forward"

    @staticmethod
    def stacked_forward(encoders: list["Encoder"], x: torch.Tensor, off: torch.Tensor,
                        lengths: torch.Tensor, T: int, affine=None) -> list[torch.Tensor]:
        """N encoders of one architecture on their own sequences, which lie in ``x`` (rows × D) at ``off``
        with ``lengths`` (N×B): model n's output B×T_n×H, T_n its own longest sequence. ``affine``: (scale,
        shift), N×D each: model n sees ``x * scale[n] + shift[n]`` (its input normalisation), folded into
        its first layer so that the models share one copy of the rows. Each model's
        arithmetic must be its own (never a function of the other models or of T), so that a model trained
        in lockstep trains the same whatever it is trained with."""
        raise NotImplementedError

    def initial_state(self, batch: int, device: torch.device | None = None) -> tuple[torch.Tensor, ...]:
        raise NotImplementedError

    def step(self, x: torch.Tensor, state: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """x: B×D one frame -> (B×H, new state)."""
        raise NotImplementedError


class _ContiguousGrad(torch.autograd.Function):
    """Identity whose gradient is made contiguous: a strided gradient (a slice of the stack's padded T) would
    take another matmul path in the layer below, whose sums would then depend on the stack."""

    @staticmethod
    def forward(ctx, x):
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g):
        return g.contiguous()


_contiguous_grad = _ContiguousGrad.apply


def _folded(w: torch.Tensor, b: torch.Tensor, affine):
    """The first layer (w N×O×D, b N×O) on ``x * scale + shift`` as a layer on ``x``."""
    if affine is None:
        return w, b
    scale, shift = affine
    return w * scale[:, None, :], b + torch.bmm(w, shift[:, :, None])[..., 0]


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

    def export_state(self):
        return [(n, (self.layers, "B", self.hidden)) for n in self._state_names]

    def lockstep_reason(self) -> str | None:
        if self.layers != 1 or self.drop.p != 0:
            return f"encoder {type(self).__name__} with several layers or dropout"
        if recurrence.compiled() is None:
            from manipred.models.lstm_kernel import why

            return f"the compiled recurrence is not available ({why()})"
        return None

    @classmethod
    def stacked_forward(cls, encoders, x, off, lengths, T, affine=None):
        """The first layer reads each sequence where it lies (one product per sequence), then each model's
        input-to-gate product on its own frames, then the compiled recurrence, one model per thread."""
        rnns = [e.rnn for e in encoders]
        own = [max(int(ln), 1) for ln in lengths.max(1).values]
        # T rounded so that every sequence's rows start 64-byte aligned in the stacked tensors: BLAS takes
        # alignment-dependent paths, and a sequence's sums must not depend on where the stack's T puts it
        widths = math.gcd(16, encoders[0].hidden, encoders[0].proj.out_features if isinstance(encoders[0].proj, nn.Linear) else 16)
        T = -(-T // (16 // widths)) * (16 // widths)
        if isinstance(encoders[0].proj, nn.Linear):
            projs = [e.proj for e in encoders]
            z = recurrence.rows_linear(*_folded(torch.stack([p.weight for p in projs]),
                                                torch.stack([p.bias for p in projs]), affine), x, off, lengths, T)
            gi = torch.stack([F.pad(_contiguous_grad(F.linear(z[n, :, :own[n]].contiguous(), r.weight_ih_l0,
                                                              cls._input_bias(r))), (0, 0, 0, T - own[n]))
                              for n, r in enumerate(rnns)])
        else:
            gi = recurrence.rows_linear(*_folded(torch.stack([r.weight_ih_l0 for r in rnns]),
                                                 torch.stack([cls._input_bias(r) for r in rnns]), affine),
                                        x, off, lengths, T)
        h = cls._recurrence(gi, rnns, lengths)
        # contiguous copies: a strided view would take another matmul path, whose sums depend on the stack's T
        return [h[n, :, :own[n]].contiguous() for n in range(len(encoders))]


@register("encoder", "lstm")
class LSTMEncoder(_Recurrent):
    """Linear projection D->proj then an LSTM (the paper: proj 64, 1 layer, hidden 64 actions / 128 forces)."""

    cell = nn.LSTM
    _state_names = ("h", "c")

    def initial_state(self, batch, device=None):
        z = torch.zeros(self.layers, batch, self.hidden, device=device)
        return (z, z.clone())

    @staticmethod
    def _input_bias(r):
        return r.bias_ih_l0 + r.bias_hh_l0

    @staticmethod
    def _recurrence(gi, rnns, lengths):
        return recurrence.lstm(gi, torch.stack([r.weight_hh_l0 for r in rnns]), lengths)


@register("encoder", "gru")
class GRUEncoder(_Recurrent):
    """Linear projection D->proj then a GRU.

    Training on the CPU in fp32 (one layer) runs the recurrence through the compiled kernel
    (``recurrence.gru`` with one model: the same math as ``nn.GRU``, tested equal within float rounding), because
    PyTorch's CPU GRU backward is several times slower than the kernel's (``benchmarks/loso_speed.md``,
    ``python benchmarks/loso_speed.py --recurrence 20``). Inference, export,
    other devices and dtypes use ``nn.GRU``."""

    cell = nn.GRU
    _state_names = ("h",)

    @staticmethod
    def _input_bias(r):
        return r.bias_ih_l0

    @staticmethod
    def _recurrence(gi, rnns, lengths):
        return recurrence.gru(gi, torch.stack([r.weight_hh_l0 for r in rnns]),
                              torch.stack([r.bias_hh_l0 for r in rnns]), lengths)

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

    def export_state(self):
        """The last R projected frames (R the receptive field, oldest first) and where they are real frames."""
        return [("buffer", ("B", self._d_in, self.receptive)), ("valid", ("B", 1, self.receptive))]

    def export_step(self, x, state):
        """A fixed buffer whose empty slots every layer's output keeps at zero: what the offline pass's left
        zero padding gives, so the outputs are the same as ``step``'s growing buffer."""
        buf, valid = state
        p = self.proj(x)
        buf = torch.cat([buf[:, :, 1:], p.unsqueeze(2)], dim=2)
        valid = torch.cat([valid[:, :, 1:], torch.ones_like(valid[:, :, :1])], dim=2)
        z = buf * valid
        for i, conv in enumerate(self.convs):
            pad = (self.kernel - 1) * self.dilations[i]
            y = torch.relu(conv(nn.functional.pad(z, (pad, 0)))) * valid
            z = self.drop(y) + (z if i > 0 else 0)
        return z[:, :, -1] + self.res(p), [buf, valid]
