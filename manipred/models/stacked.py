"""Stacked (batched) forward and loss of N ``ManipulationNet``s with the same architecture: every weight is
one ``N × …`` tensor (``manipred.models.lockstep`` trains them). The same math as ``ManipulationNet.forward``
and the heads' losses, model by model; nothing mixes models.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from manipred.models import recurrence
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
        ctx.compiled = k = recurrence.compiled(rows.x) if w.dtype == rows.x.dtype else None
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
        h = recurrence.lstm(gi.view(N, B, T, -1), P["encoder.rnn.weight_hh_l0"])
    else:
        h = recurrence.gru(gi.view(N, B, T, -1), P["encoder.rnn.weight_hh_l0"], P["encoder.rnn.bias_hh_l0"])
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
