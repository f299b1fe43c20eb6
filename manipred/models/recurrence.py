"""The recurrences of N stacked models (``manipred.models.stacked``; ``GRUEncoder`` trains through ``gru`` with
N = 1): the LSTM's and the GRU's, each a hand-written forward and backward compiled in ``lstm_kernel.cpp`` for
fp32 CPU tensors when it builds, and otherwise the same math in Python (the reference the tests compare the
kernel against).
"""
from __future__ import annotations

import torch


def compiled(x: torch.Tensor):
    """The compiled kernels for fp32 CPU tensors like ``x`` (None: the Python code)."""
    if x.device.type != "cpu" or x.dtype != torch.float32:
        return None
    from manipred.models.lstm_kernel import kernel

    return kernel()


class _LSTM(torch.autograd.Function):
    """The LSTM recurrence for stacked models with a hand-written backward: per time step 6 small ops (one
    bmm) instead of autograd's ~25 nodes; the weight gradient is one einsum over all steps at the end. On
    the CPU in fp32 the same loop runs compiled (``lstm_kernel.cpp``) when it builds."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor) -> torch.Tensor:
        k = compiled(gi)
        if k is not None:  # the same loop, compiled (manipred/models/lstm_kernel.cpp)
            h, hprev, A, C, TC = k.forward(gi, w_hh)
            ctx.save_for_backward(w_hh, A, C, TC, hprev)
            ctx.compiled = k
            return h
        ctx.compiled = None
        N, B, T, G = gi.shape
        H = G // 4
        A = gi.new_empty(T, N, B, G)  # sigmoid of every gate pre-activation (the g part is unused)
        GG = gi.new_empty(T, N, B, H)  # tanh of the g gate
        C = gi.new_empty(T, N, B, H)
        Hs = gi.new_empty(T + 1, N, B, H)
        Hs[0].zero_()
        c = gi.new_zeros(N, B, H)
        wt = w_hh.transpose(1, 2)
        for t, x in enumerate(gi.unbind(2)):
            g = torch.baddbmm(x, Hs[t], wt)
            a = A[t]
            a.copy_(torch.sigmoid(g))
            gg = GG[t]
            gg.copy_(torch.tanh(g[..., 2 * H:3 * H]))
            c = torch.addcmul(a[..., H:2 * H] * c, a[..., :H], gg)
            C[t] = c
            Hs[t + 1] = a[..., 3 * H:] * torch.tanh(c)
        ctx.save_for_backward(w_hh, A, GG, C, Hs)
        return Hs[1:].permute(1, 2, 0, 3)

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        # Everything per time step (N×B×4H, in cache); whole-sequence elementwise passes over N×B×T×4H
        # tensors were memory-bound and slower than the loop itself.
        if ctx.compiled is not None:
            w_hh, A, C, TC, hprev = ctx.saved_tensors
            return tuple(ctx.compiled.backward(dout, w_hh, A, C, TC, hprev))
        w_hh, A, GG, C, Hs = ctx.saved_tensors
        T, N, B, G = A.shape
        H = G // 4
        dH = dout.permute(2, 0, 1, 3)
        dG = torch.empty_like(A)
        dh_next = torch.zeros_like(C[0])
        dc = torch.zeros_like(C[0])
        zero = torch.zeros_like(C[0])
        for t in range(T - 1, -1, -1):
            a, gg = A[t], GG[t]
            i, f, o = a[..., :H], a[..., H:2 * H], a[..., 3 * H:]
            tc = torch.tanh(C[t])
            dh = dH[t] + dh_next
            do = dh * tc
            dc = dc + dh * o * (1 - tc * tc)
            da = a * (1 - a)  # sigmoid'
            d = torch.cat([dc * gg * da[..., :H], dc * (C[t - 1] if t else zero) * da[..., H:2 * H],
                           dc * i * (1 - gg * gg), do * da[..., 3 * H:]], -1, out=dG[t])
            dc = dc * f
            dh_next = torch.bmm(d, w_hh)
        dw = torch.einsum("tnbg,tnbh->ngh", dG, Hs[:-1])
        return dG.permute(1, 2, 0, 3), dw


def lstm(gi: torch.Tensor, w_hh: torch.Tensor) -> torch.Tensor:
    """gi N×B×T×4H (input part and both biases), w_hh N×4H×H -> h N×B×T×H (PyTorch's gate order i, f, g, o)."""
    return _LSTM.apply(gi, w_hh)


class _GRU(torch.autograd.Function):
    """The GRU recurrence for stacked models, compiled (``lstm_kernel.cpp``: ``gru_forward``/``gru_backward``, one
    model per thread, the weight and bias gradients one bmm and one sum over all steps at the end). For fp32 CPU
    tensors when the kernel builds; otherwise ``gru_loop``."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, k) -> torch.Tensor:
        h, hprev, S = k.gru_forward(gi, w_hh, b_hh)
        ctx.save_for_backward(w_hh, S, hprev)
        ctx.compiled = k
        return h

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        w_hh, S, hprev = ctx.saved_tensors
        dgi, dw, db = ctx.compiled.gru_backward(dout, w_hh, S, hprev)
        return dgi, dw, db, None


def gru_loop(gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
    """``gru`` in Python (autograd through every step): the fallback, and the reference the kernel is tested on."""
    N, B, T, G = gi.shape
    H = G // 3
    h = gi.new_zeros(N, B, H)
    wt = w_hh.transpose(1, 2)
    bh = b_hh[:, None, :]
    out = []
    for x in gi.unbind(2):
        gh = torch.baddbmm(bh, h, wt)
        rz = torch.sigmoid(x[..., :2 * H] + gh[..., :2 * H])
        n = torch.tanh(x[..., 2 * H:] + rz[..., :H] * gh[..., 2 * H:])
        z = rz[..., H:]
        h = n + z * (h - n)
        out.append(h)
    return torch.stack(out, 2)


def gru(gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
    """gi N×B×T×3H (input part + b_ih), PyTorch's gate order r, z, n; b_hh's n part stays inside r·(…)."""
    k = compiled(gi)
    if k is None or w_hh.dtype != torch.float32 or b_hh.dtype != torch.float32:
        return gru_loop(gi, w_hh, b_hh)
    return _GRU.apply(gi, w_hh, b_hh, k)
