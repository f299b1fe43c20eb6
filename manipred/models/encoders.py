"""Causal temporal encoders: features B×T×D -> hidden B×T×H, the output at frame t from frames <= t; each also
streams (``step(x_t, state) -> (h_t, state)`` from ``initial_state(batch)``)."""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from manipred.core.errors import ConfigError
from manipred.core.registry import register
from manipred.models import lstm_kernel, recurrence


class Encoder(nn.Module):
    """Base: ``forward(x, lengths)`` over a padded batch; ``step`` for one frame at a time. The training engine and
    export read capabilities, never the class: ``lockstep_reason()`` (None: ``stacked_forward`` trains it in
    lockstep) and ``export_state``/``export_step`` (a fixed-shape streaming state for ONNX)."""

    out_dim: int

    def fit_data(self, sequences: list[torch.Tensor]) -> None:
        """Set what the encoder takes from the training inputs (each T×D, as it sees them) in buffers."""

    def export_state(self) -> list[tuple[str, tuple]]:
        """[(name, shape with 'B' for the batch)] of the exported step's state (zeros start a sequence)."""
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
        """N encoders of one architecture on their own sequences, which lie in ``x`` (rows × D) at ``off`` with
        ``lengths`` (N×B): model n's output B×T_n×H, T_n its longest sequence. ``affine``: (scale, shift), N×D
        each, model n's input normalisation, folded into its first layer so the models share one copy of the
        rows. A model's arithmetic must never depend on the other models or on T, so that it trains the same
        whatever it is trained with."""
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


def _folded(w: torch.Tensor, b: torch.Tensor, affine):
    """The first layer (w N×O×D, b N×O) on ``x * scale + shift`` as a layer on ``x``."""
    if affine is None:
        return w, b
    scale, shift = affine
    # one product per model: a batched product over the N models sums in an order that depends on N
    return w * scale[:, None, :], b + torch.stack([wn @ sn for wn, sn in zip(w, shift)])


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
        self.out_dim = self.hidden = hidden
        self.layers = layers

    def forward(self, x: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        # padding sits after each sequence's end: a plain pass equals the packed one on every valid frame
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
            return f"the compiled recurrence is not available ({lstm_kernel.why()})"
        return None

    @classmethod
    def stacked_forward(cls, encoders, x, off, lengths, T, affine=None):
        """The first layer reads each sequence where it lies (one product per sequence), then each model's
        input-to-gate product on its own frames, then the compiled recurrence, one model per thread."""
        rnns = [e.rnn for e in encoders]
        own = [max(int(ln), 1) for ln in lengths.max(1).values]
        # T rounded so that every sequence's rows start 64-byte aligned in the stacked tensors: BLAS takes
        # alignment-dependent paths, and a sequence's sums must not depend on where the stack's T puts it
        linear = isinstance(encoders[0].proj, nn.Linear)
        widths = math.gcd(16, encoders[0].hidden, encoders[0].proj.out_features if linear else 16)
        T = -(-T // (16 // widths)) * (16 // widths)
        if linear:
            projs = [e.proj for e in encoders]
            z = recurrence.rows_linear(*_folded(torch.stack([p.weight for p in projs]),
                                                torch.stack([p.bias for p in projs]), affine), x, off, lengths, T)
            # unbind, not z[n]: each indexing's backward would add a zero gradient of the whole stack (N² work)
            gi = torch.stack([F.pad(_ContiguousGrad.apply(F.linear(zn[:, :own[n]].contiguous(), r.weight_ih_l0,
                                                                   cls._input_bias(r))), (0, 0, 0, T - own[n]))
                              for n, (zn, r) in enumerate(zip(z.unbind(0), rnns))])
        else:
            gi = recurrence.rows_linear(*_folded(torch.stack([r.weight_ih_l0 for r in rnns]),
                                                 torch.stack([cls._input_bias(r) for r in rnns]), affine),
                                        x, off, lengths, T)
        h = cls._recurrence(gi, rnns, lengths)
        # contiguous copies: a strided view would take another matmul path, whose sums depend on the stack's T
        return [hn[:, :own[n]].contiguous() for n, hn in enumerate(h.unbind(0))]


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
    """Linear projection D->proj then a GRU. One-layer fp32 CPU training runs the recurrence (the math of
    ``nn.GRU``) through the compiled kernel; everything else uses ``nn.GRU``."""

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
        self.convs = nn.ModuleList(nn.Conv1d(d_in if i == 0 else hidden, hidden, kernel, dilation=dil)
                                   for i, dil in enumerate(self.dilations))
        self.res = nn.Linear(d_in, hidden) if d_in != hidden else nn.Identity()
        self.drop = nn.Dropout(dropout)
        self.out_dim = hidden
        self.receptive = 1 + sum((kernel - 1) * d for d in self.dilations)
        self._d_in = d_in

    def _convs(self, z: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """z: B×C×T, left-padded so output t sees <= t; ``valid`` (B×1×T): slots each layer's output keeps."""
        for i, conv in enumerate(self.convs):
            y = torch.relu(conv(nn.functional.pad(z, ((self.kernel - 1) * self.dilations[i], 0))))
            z = self.drop(y if valid is None else y * valid) + (z if i > 0 else 0)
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
        """A fixed buffer whose empty slots every layer keeps at zero, as the offline pass's left zero padding does:
        the outputs of ``step``'s growing buffer."""
        buf, valid = state
        p = self.proj(x)
        buf = torch.cat([buf[:, :, 1:], p.unsqueeze(2)], dim=2)
        valid = torch.cat([valid[:, :, 1:], torch.ones_like(valid[:, :, :1])], dim=2)
        return self._convs(buf * valid, valid)[:, :, -1] + self.res(p), [buf, valid]
