"""The compiled recurrences (``lstm_kernel.cpp``, fp32 CPU) of N stacked one-layer LSTMs or GRUs, one model per
thread. ``lengths`` (N×B): each model's gradients sum over its own sequences' frames only, so its result does not
depend on the padded length of the stack it is in. Without the kernel nothing here runs (``lstm_kernel.why``).
"""
from __future__ import annotations

import torch


def compiled(x: torch.Tensor | None = None):
    """The compiled kernels for fp32 CPU tensors like ``x`` (None: not available here)."""
    if x is not None and (x.device.type != "cpu" or x.dtype != torch.float32):
        return None
    from manipred.models.lstm_kernel import kernel

    return kernel()


class _LSTM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, lengths: torch.Tensor, k) -> torch.Tensor:
        h, hprev, A, C, TC = k.forward(gi, w_hh)
        ctx.save_for_backward(w_hh, A, C, TC, hprev, lengths)
        ctx.k = k
        return h

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        w_hh, A, C, TC, hprev, lengths = ctx.saved_tensors
        dgi, dw = ctx.k.backward(dout, w_hh, A, C, TC, hprev, lengths)
        return dgi, dw, None, None


class _GRU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, lengths: torch.Tensor, k):
        h, hprev, S = k.gru_forward(gi, w_hh, b_hh)
        ctx.save_for_backward(w_hh, S, hprev, lengths)
        ctx.k = k
        return h

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        w_hh, S, hprev, lengths = ctx.saved_tensors
        dgi, dw, db = ctx.k.gru_backward(dout, w_hh, S, hprev, lengths)
        return dgi, dw, db, None, None


def _lengths(gi: torch.Tensor, lengths: torch.Tensor | None) -> torch.Tensor:
    N, B, T = gi.shape[:3]
    return torch.full((N, B), T, dtype=torch.long) if lengths is None else lengths.to("cpu", torch.long).contiguous()


def lstm(gi: torch.Tensor, w_hh: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
    """gi N×B×T×4H (input part and both biases), w_hh N×4H×H -> h N×B×T×H (PyTorch's gate order i, f, g, o)."""
    return _LSTM.apply(gi, w_hh, _lengths(gi, lengths), compiled(gi))


def gru(gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
    """gi N×B×T×3H (input part + b_ih), PyTorch's gate order r, z, n; b_hh's n part stays inside r·(…)."""
    return _GRU.apply(gi, w_hh, b_hh, _lengths(gi, lengths), compiled(gi))


class _Rows(torch.autograd.Function):
    """The first layer on sequences left where they lie in one frame tensor (``x[off[n, b] : + len[n, b]]``):
    N×B×T×O out, padded frames 0; gradients for the weight and bias, from each sequence's own frames."""

    @staticmethod
    def forward(ctx, w: torch.Tensor, b: torch.Tensor | None, x: torch.Tensor, off: torch.Tensor,
                lengths: torch.Tensor, T: int, k) -> torch.Tensor:
        ctx.save_for_backward(x, off, lengths)
        ctx.k, ctx.has_bias = k, b is not None
        return k.rows_forward(x, off, lengths, w, b, T)

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        x, off, lengths = ctx.saved_tensors
        dw, db = ctx.k.rows_backward(dout, x, off, lengths, ctx.has_bias)
        return dw, db if ctx.has_bias else None, None, None, None, None, None


def rows_linear(w: torch.Tensor, b: torch.Tensor | None, x: torch.Tensor, off: torch.Tensor, lengths: torch.Tensor,
                T: int) -> torch.Tensor:
    """w N×O×D, b N×O, x rows×D, off/lengths N×B -> N×B×T×O."""
    return _Rows.apply(w, b, x, off, lengths, T, compiled(x))
