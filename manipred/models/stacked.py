"""Stacked (batched) forward and loss of N ``ManipulationNet``s with the same architecture: every weight is
one ``N × …`` tensor (``manipred.models.lockstep`` trains them). The same math as ``ManipulationNet.forward``
and the heads' losses, model by model; nothing mixes models.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from manipred.models.heads import ActionHead


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    """x N×R×I, w N×O×I, b N×O -> N×R×O."""
    if b is None:
        return torch.bmm(x, w.transpose(1, 2))
    return torch.baddbmm(b[:, None, :], x, w.transpose(1, 2))


@dataclass
class Rows:
    """A stacked batch's inputs left where they are: model n's sequence b is ``x[off[n, b] : off[n, b] + length[n, b]]``
    (length 0: an empty slot), padded to T frames. The first layer reads them in place, one matmul per
    sequence, instead of a gathered N×B×T×D copy (141 MB per step for 20 HOG models, slower than the matmul)."""

    x: torch.Tensor  # rows × D
    off: list[list[int]]
    length: list[list[int]]
    T: int
    # bf16 rows: where the gathered copy goes when it fits (reused step after step by lockstep's loop, which runs one
    # forward and backward at a time; a fresh 100 MB buffer per step cost more page faults than the copy itself)
    buffer: torch.Tensor | None = None

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return len(self.off), len(self.off[0]), self.T, self.x.shape[1]


class _RowsLinear(torch.autograd.Function):
    """``_linear`` of ``Rows`` (N×B×T×O out; padded frames 0, which no valid output depends on: the
    recurrence is causal and the losses mask them); the gradient is for the weight and bias only, from
    the valid frames. Compiled (``lstm_kernel.cpp``, one model per thread) for fp32 CPU tensors."""

    @staticmethod
    def forward(ctx, w: torch.Tensor, b: torch.Tensor | None, rows: Rows) -> torch.Tensor:
        ctx.rows, ctx.has_bias = rows, b is not None
        ctx.compiled = k = _kernel(rows.x) if w.dtype == rows.x.dtype else None
        if k is not None:  # the same matmuls, one model per thread (manipred/models/lstm_kernel.cpp)
            ctx.index = torch.tensor(rows.off), torch.tensor(rows.length)
            return k.rows_forward(rows.x, *ctx.index, w, b, rows.T)
        N, B, T, _ = rows.shape
        out = w.new_zeros(N, B, T, w.shape[1])
        for n in range(N):
            wt = w[n].t()
            for k in range(B):
                o, ln = rows.off[n][k], rows.length[n][k]
                if ln:
                    seq = rows.x[o:o + ln]
                    if b is None:
                        torch.mm(seq, wt, out=out[n, k, :ln])
                    else:
                        torch.addmm(b[n], seq, wt, out=out[n, k, :ln])
        return out

    @staticmethod
    def backward(ctx, dout: torch.Tensor):
        rows = ctx.rows
        if ctx.compiled is not None:
            dw, db = ctx.compiled.rows_backward(dout, rows.x, *ctx.index, ctx.has_bias)
            return dw, db if ctx.has_bias else None, None
        N, B, T, D = rows.shape
        dw = dout.new_zeros(N, dout.shape[-1], D)
        db = dout.new_zeros(N, dout.shape[-1]) if ctx.has_bias else None
        for n in range(N):
            for k in range(B):
                o, ln = rows.off[n][k], rows.length[n][k]
                if ln:
                    dw[n].addmm_(dout[n, k, :ln].t(), rows.x[o:o + ln])
                    if db is not None:
                        db[n] += dout[n, k, :ln].sum(0)
        return dw, db, None


def _gathered(rows: Rows) -> torch.Tensor:
    """The rows of every model's sequences as one N×(B·T)×D copy, padded frames 0. Each sequence is a contiguous
    slice of ``rows.x``: one copy per sequence (10 ms for 20 HOG models' bf16 batch; ``index_select`` of the
    same rows took 88 ms)."""
    N, B, T, D = rows.shape
    buf = rows.buffer
    if buf is not None and buf.dtype == rows.x.dtype and buf.numel() >= N * B * T * D:
        out = buf[:N * B * T * D].view(N, B, T, D)
    else:
        out = rows.x.new_empty(N, B, T, D)
    for n in range(N):
        for k in range(B):
            o, ln = rows.off[n][k], rows.length[n][k]
            if ln:
                out[n, k, :ln].copy_(rows.x[o:o + ln])
            if ln < T:
                out[n, k, ln:].zero_()
    return out.view(N, B * T, D)


def _first(x: "torch.Tensor | Rows", w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    """The first layer on the stacked inputs (a tensor N×B×T×D or ``Rows``) -> N×(B·T)×O."""
    N, B, T, _ = x.shape
    if isinstance(x, Rows) and x.x.dtype == torch.bfloat16:
        # bf16-mixed: the rows gathered, then one bf16 bmm each way, as autocast runs a Linear (for these shapes
        # 3–4x torch's fp32 rate on the Zen 4's AVX512-BF16); padded frames get the bias, which nothing reads
        y = torch.bmm(_gathered(x), w.to(torch.bfloat16).transpose(1, 2)).float()
        return y if b is None else y + b[:, None, :]
    if isinstance(x, Rows):
        return _RowsLinear.apply(w, b, x).view(N, B * T, -1)
    return _linear(x.reshape(N, B * T, -1), w, b)


class _LSTM(torch.autograd.Function):
    """The LSTM recurrence for stacked models with a hand-written backward: per time step 6 small ops (one
    bmm) instead of autograd's ~25 nodes; the weight gradient is one einsum over all steps at the end. On
    the CPU in fp32 the same loop runs compiled (``lstm_kernel.cpp``) when it builds."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor) -> torch.Tensor:
        k = _kernel(gi)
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


def _kernel(gi: torch.Tensor):
    """The compiled kernels for fp32 CPU tensors (None: the Python code)."""
    if gi.device.type != "cpu" or gi.dtype != torch.float32:
        return None
    from manipred.models.lstm_kernel import kernel

    return kernel()


def _lstm(gi: torch.Tensor, w_hh: torch.Tensor) -> torch.Tensor:
    """gi N×B×T×4H (input part and both biases), w_hh N×4H×H -> h N×B×T×H (PyTorch's gate order i, f, g, o)."""
    return _LSTM.apply(gi, w_hh)


class _GRU(torch.autograd.Function):
    """The GRU recurrence for stacked models, compiled (``lstm_kernel.cpp``: ``gru_forward``/``gru_backward``, one
    model per thread, the weight and bias gradients one bmm and one sum over all steps at the end). For fp32 CPU
    tensors when the kernel builds; otherwise ``_gru_loop``."""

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


def _gru_loop(gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
    """``_gru`` in Python (autograd through every step): the fallback, and the reference the kernel is tested on."""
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


def _gru(gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
    """gi N×B×T×3H (input part + b_ih), PyTorch's gate order r, z, n; b_hh's n part stays inside r·(…)."""
    k = _kernel(gi)
    if k is None or w_hh.dtype != torch.float32 or b_hh.dtype != torch.float32:
        return _gru_loop(gi, w_hh, b_hh)
    return _GRU.apply(gi, w_hh, b_hh, k)


def stacked_forward(kind: str, heads: dict, P: dict[str, torch.Tensor], x: "torch.Tensor | Rows",
                    class_mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """x N×B×T×D (or ``Rows``), class_mask N×B×C -> {head: N×B×T×out}; the same math as
    ``ManipulationNet.forward`` on every valid frame."""
    N, B, T, D = x.shape
    b_in = P["encoder.rnn.bias_ih_l0"] + P["encoder.rnn.bias_hh_l0"] if kind == "lstm" else P["encoder.rnn.bias_ih_l0"]
    if "encoder.proj.weight" in P:
        z = _first(x, P["encoder.proj.weight"], P.get("encoder.proj.bias"))
        gi = _linear(z, P["encoder.rnn.weight_ih_l0"], b_in)
    else:
        gi = _first(x, P["encoder.rnn.weight_ih_l0"], b_in)
    if kind == "lstm":
        h = _lstm(gi.view(N, B, T, -1), P["encoder.rnn.weight_hh_l0"])
    else:
        h = _gru(gi.view(N, B, T, -1), P["encoder.rnn.weight_hh_l0"], P["encoder.rnn.bias_hh_l0"])
    hf = h.reshape(N, B * T, -1)
    out = {}
    for name in heads:
        y = _linear(hf, P[f"heads.{name}.fc.weight"], P[f"heads.{name}.fc.bias"]).view(N, B, T, -1)
        if name == "action" or isinstance(heads[name], ActionHead):
            y = y.masked_fill(~class_mask[:, :, None, :], torch.finfo(y.dtype).min)
        out[name] = y
    return out


def stacked_loss(heads: dict, out: dict, batch: dict, parts: dict | None = None) -> torch.Tensor:
    """Per-model loss N (the weighted sum of the head losses over each model's valid frames). ``parts``: filled
    with each head's own per-model loss (N, detached), what ``ManipulationModule`` logs as ``train/loss_HEAD``."""
    valid = batch["mask"]  # N×B×T
    total = 0.0
    for name, head in heads.items():
        y = out[name]
        if isinstance(head, ActionHead):
            tgt = batch["target"][:, :, None].expand(valid.shape)
            ce = F.cross_entropy(y.reshape(-1, y.shape[-1]), tgt.reshape(-1), reduction="none",
                                 label_smoothing=head.label_smoothing).view(valid.shape)
            n = valid.sum((1, 2))
            loss = torch.where(valid, ce, 0.0).sum((1, 2)) / n.clamp(min=1)
        else:
            w = valid & batch["has_forces"][:, :, None]
            se = ((y - batch["forces"]) ** 2).sum(-1)
            n = w.sum((1, 2)) * y.shape[-1]
            loss = torch.where(w, se, 0.0).sum((1, 2)) / n.clamp(min=1)
        if parts is not None:
            parts[name] = loss.detach()
        total = total + head.weight * loss
    return total
