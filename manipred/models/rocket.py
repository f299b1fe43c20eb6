"""A causal MiniRocket encoder (Dempster, Schmidt, Webb, KDD 2021), streamed in O(1) per frame: MiniRocket's 84
kernels, dilations, channel combinations and quantile biases, but a causal convolution (left zero padding) and
PPVs pooled over each prefix. Only the head trains. ``forward`` and ``step`` run the same elementwise arithmetic
in the same order, so every feature is bit-identical.
"""
from __future__ import annotations

import hashlib
import itertools
import math

import numpy as np
import torch

from manipred.core.errors import ConfigError
from manipred.models.encoders import Encoder
from manipred.core.registry import register

LENGTH = 9
# the three positions of weight 2 (of 9) in each of the 84 kernels
POSITIVE = torch.tensor(list(itertools.combinations(range(LENGTH), 3)))
N_KERNELS = len(POSITIVE)
WEIGHTS = torch.full((LENGTH, N_KERNELS), -1.0).scatter_(0, POSITIVE.T, 2.0)  # tap × kernel: -1 or 2


def kernel_outputs(taps: list[torch.Tensor]) -> torch.Tensor:
    """The 9 taps, each ...×84 (tap j sees frame t - (8 - j) * dilation) -> the 84 outputs, summed in tap order
    (weights -1 and 2 multiply exactly, so this order gives both paths the same bits)."""
    w = WEIGHTS.to(taps[0])
    total = taps[0] * w[0]
    for j in range(1, LENGTH):
        total = total + taps[j] * w[j]
    return total


def quantile_sequence(n: int) -> np.ndarray:
    """MiniRocket's low-discrepancy quantiles: the fractional parts of k * golden ratio, k = 1..n."""
    return (np.arange(1, n + 1) * ((math.sqrt(5) + 1) / 2)) % 1


@register("encoder", "minirocket")
class MiniRocketEncoder(Encoder):
    """Causal MiniRocket features per frame: ``84 × dilations × biases`` prefix PPVs.

    Args:
        dilations: how many, spaced exponentially from 1 to (L-1)/8, L the longest training series (repeats on
            short series each get their own channels and biases).
        biases: features per kernel and dilation, from quantiles of its convolution output.
        max_channels: the most input channels one kernel sums (MiniRocket: 9).
        standardize: standardise each feature with the training frames' mean and std.
        cache_mb: MB of training series' features (fixed after ``fit_data``) kept while training, so later
            epochs only run the head; 0: recompute every batch.
    """

    def __init__(self, input_dim: int, dilations: int = 8, biases: int = 4, max_channels: int = 9,
                 standardize: bool = True, cache_mb: int = 1024) -> None:
        super().__init__()
        if not isinstance(cache_mb, int) or isinstance(cache_mb, bool) or cache_mb < 0:
            raise ConfigError(f"encoder minirocket: cache_mb must be an integer >= 0, got {cache_mb!r}")
        self.cache_mb = cache_mb
        self._clear_cache()
        for name, v in (("dilations", dilations), ("biases", biases), ("max_channels", max_channels)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"encoder minirocket: {name} must be a positive integer, got {v!r}")
        self.input_dim, self.n_dil, self.n_bias, self.standardize = input_dim, dilations, biases, standardize
        pairs = dilations * N_KERNELS
        # 2^U(0, log2(c + 1)) channels each, c = min(D, max_channels); unused slots read an appended zero channel
        c = min(input_dim, max_channels)
        counts = (2 ** (torch.rand(pairs) * math.log2(c + 1))).long().clamp(1, c)
        channels = torch.full((pairs, c), input_dim, dtype=torch.long)
        for p in range(pairs):
            channels[p, :counts[p]] = torch.randperm(input_dim)[:counts[p]]
        self.register_buffer("channels", channels)
        self.register_buffer("dilation", 2 ** torch.arange(dilations))  # until fit_data sets them from the data
        self.register_buffer("bias", torch.zeros(dilations, N_KERNELS, biases))
        self.out_dim = pairs * biases
        self.register_buffer("feature_mean", torch.zeros(self.out_dim))
        self.register_buffer("feature_std", torch.ones(self.out_dim))
        # fit_data draws its examples from this seed (set with the weights), never from the global RNG
        self.register_buffer("fit_seed", torch.randint(0, 2 ** 31 - 1, ()))

    def _sums(self, x: torch.Tensor) -> torch.Tensor:
        """x ...×D -> each (dilation, kernel) pair's channel sum ...×(dilations·84), added channel by channel."""
        xp = torch.cat([x, torch.zeros_like(x[..., :1])], dim=-1)
        g = xp.index_select(-1, self.channels.flatten()).unflatten(-1, self.channels.shape)  # ...×pairs×c
        z = g[..., 0]
        for j in range(1, g.shape[-1]):
            z = z + g[..., j]
        return z

    def _outputs(self, x: torch.Tensor) -> torch.Tensor:
        """x B×T×D -> causal convolution outputs B×T×dilations×84 (left zero padding)."""
        B, T, _ = x.shape
        z = self._sums(x).view(B, T, self.n_dil, N_KERNELS)
        out = []
        for i, d in enumerate(self.dilation.tolist()):
            pad = (LENGTH - 1) * d
            zp = torch.cat([z.new_zeros(B, pad, N_KERNELS), z[:, :, i]], dim=1)
            out.append(kernel_outputs([zp[:, j * d:j * d + T] for j in range(LENGTH)]))
        return torch.stack(out, dim=2)

    def _scale(self, count: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(a, b) with features = positive counts * a - b (the mean over the prefix, standardised)."""
        if not self.standardize:
            return 1 / count, torch.zeros((), device=count.device)
        return 1 / (count * self.feature_std), self.feature_mean / self.feature_std

    def _positive_counts(self, x: torch.Tensor) -> torch.Tensor:
        """B×T×F: how many frames of the prefix up to t have a convolution output above each bias."""
        c = self._outputs(x)
        return (c[..., None] > self.bias).flatten(2).cumsum(1, dtype=x.dtype)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        if self.training and lengths is not None and self.cache_mb and not x.requires_grad:
            return self._cached(x, lengths)
        return self._features(x)

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        # padding sits after each sequence's end and the pooling is cumulative: valid frames never see it
        count = torch.arange(1, x.shape[1] + 1, device=x.device, dtype=x.dtype)[:, None]
        a, b = self._scale(count)
        return self._positive_counts(x) * a - b

    # -- the training cache: a series' features depend on its frames and the fitted buffers only ------------
    def _clear_cache(self) -> None:
        self._cache: dict = {}
        self._cache_bytes = 0

    def __getstate__(self):  # copies (inner tuning models) start with an empty cache
        state = self.__dict__.copy()
        state["_cache"], state["_cache_bytes"] = {}, 0
        return state

    def _load_from_state_dict(self, *args, **kwargs):
        self._clear_cache()
        super()._load_from_state_dict(*args, **kwargs)

    def _cached(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """The padded batch's features row by row from the cache (padding frames 0: the losses mask them)."""
        B, T, _ = x.shape
        ns = [int(n) for n in lengths.tolist()]
        raw = x.detach().cpu().contiguous().view(torch.uint8).view(B, T, -1)  # bytes of any dtype (bf16 too)
        keys = [(n, x.dtype, x.device, hashlib.blake2b(raw[b, :n].numpy().tobytes(), digest_size=16).digest())
                for b, n in enumerate(ns)]
        new = [b for b, k in enumerate(keys) if k not in self._cache]
        if new:
            t = max(ns[b] for b in new)
            f = self._features(x[new, :t])
            for r, b in enumerate(new):
                if self._cache_bytes >= self.cache_mb * 2 ** 20:
                    break
                self._cache[keys[b]] = f[r, :ns[b]].clone()
                self._cache_bytes += ns[b] * self.out_dim * f.element_size()
        rows = [self._cache.get(k) for k in keys]
        rows = [r if r is not None else f[new.index(b), :ns[b]] for b, r in enumerate(rows)]
        out = torch.nn.utils.rnn.pad_sequence(rows, batch_first=True)  # one copy, not one per row
        return torch.nn.functional.pad(out, (0, 0, 0, T - out.shape[1])) if out.shape[1] < T else out

    # -- streaming: a ring buffer of the channel sums, the running positive counts ------------------------
    def ring_size(self) -> int:
        return (LENGTH - 1) * int(self.dilation.max()) + 1

    def export_state(self):
        """Fixed-shape already (``export_step`` is ``step``): the ring of recent inputs, counts, frame count."""
        return [("ring", ("B", self.ring_size(), self.n_dil * N_KERNELS)), ("sums", ("B", self.out_dim)),
                ("count", ("B", 1))]

    def initial_state(self, batch, device=None):
        dev = device if device is not None else self.bias.device
        return (torch.zeros(batch, self.ring_size(), self.n_dil * N_KERNELS, device=dev),
                torch.zeros(batch, self.out_dim, device=dev), torch.zeros(batch, 1, device=dev))

    def step(self, x, state):
        """One frame; the ring buffer of ``state`` is updated in place (O(1) per frame, not O(ring))."""
        ring, sums, count = state
        B, R = ring.shape[0], ring.shape[1]
        t = count.long()  # B×1: frames seen so far
        rows = torch.arange(B, device=ring.device)
        ring[rows, (t[:, 0] % R)] = self._sums(x)
        lag = (LENGTH - 1 - torch.arange(LENGTH, device=ring.device))[None, :] * self.dilation[:, None]  # dil×9
        frame = t[:, :, None] - lag[None]  # B×dil×9: the frame each tap sees
        # every column of the tapped rows (one index_select), then each dilation's own 84 columns
        flat = (rows[:, None, None] * R + frame % R).flatten()
        z = ring.view(B * R, -1).index_select(0, flat).view(B, self.n_dil, LENGTH, self.n_dil, N_KERNELS)
        z = torch.diagonal(z, dim1=1, dim2=3).permute(0, 3, 1, 2)  # B×dil×9×84
        z = torch.where((frame >= 0)[..., None], z, torch.zeros_like(z))  # before frame 0: padding
        c = kernel_outputs(list(z.unbind(2)))  # B×dil×84
        sums = sums + (c[..., None] > self.bias).to(x.dtype).flatten(1)
        count = count + 1
        a, b = self._scale(count)
        return sums * a - b, (ring, sums, count)

    @torch.no_grad()
    def fit_data(self, sequences: list[torch.Tensor]) -> None:
        """Dilations from the longest training series, biases from quantiles of each (dilation, kernel)'s output on
        a random training series (MiniRocket's rule), then the features' mean and std over the training frames."""
        self._clear_cache()
        seqs = [s for s in sequences if len(s)]
        if not seqs:
            raise ConfigError("encoder minirocket: no training frames to fit its biases on")
        gen = torch.Generator().manual_seed(int(self.fit_seed))
        longest = max(len(s) for s in seqs)
        top = math.log2(max((longest - 1) / (LENGTH - 1), 1.0))
        self.dilation.copy_(torch.from_numpy(np.floor(2 ** np.linspace(0, top, self.n_dil)).astype(np.int64)))
        dev = self.bias.device
        pick = torch.randint(len(seqs), (self.n_dil, N_KERNELS), generator=gen)
        q = torch.from_numpy(quantile_sequence(self.out_dim).reshape(self.n_dil, N_KERNELS, self.n_bias))
        for e in pick.unique().tolist():
            c = self._outputs(seqs[e].to(dev, torch.float32)[None])[0].double()  # T×dil×84
            for i, k in (pick == e).nonzero().tolist():
                self.bias[i, k] = torch.quantile(c[:, i, k], q[i, k].to(c)).to(self.bias)
        if self.standardize:
            s1 = torch.zeros(self.out_dim, dtype=torch.float64, device=dev)
            s2, n = torch.zeros_like(s1), 0
            for s in seqs:
                f = self._positive_counts(s.to(dev, torch.float32)[None])[0].double()
                f = f / torch.arange(1, len(f) + 1, device=dev, dtype=f.dtype)[:, None]
                s1, s2, n = s1 + f.sum(0), s2 + (f * f).sum(0), n + len(f)
            mean = s1 / n
            std = (s2 / n - mean * mean).clamp_min(0).sqrt()
            self.feature_mean.copy_(mean.float())
            self.feature_std.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)).float())
