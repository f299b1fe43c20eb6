"""Shared code for the torch backbones: device/precision handling, preprocessing, batched forward, weights.

``precision``: "fp32"; "bf16" casts the model and its input to bfloat16; "bf16-autocast" runs the fp32 model under
``torch.autocast``; "auto" is "bf16" where the device computes bf16 natively, else "fp32" (emulated bf16 is much
slower). A backbone's ``precision``, and so its cache key, is the resolved one.
"""
from __future__ import annotations

import warnings
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Callable, Literal, Sequence, get_args

import numpy as np
import torch
from torch import nn

from manipred.features.backbones.base import Backbone
from manipred.core.errors import ConfigError

Precision = Literal["fp32", "bf16", "bf16-autocast", "auto"]  # the type of a backbone's ``precision`` argument
PRECISIONS = get_args(Precision)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
HALF_MEAN = (0.5, 0.5, 0.5)   # TF-ported weights (EfficientNet-Lite): x / 127.5 - 1
HALF_STD = (0.5, 0.5, 0.5)


def native_bf16(device: torch.device) -> bool:
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    return any(getattr(torch.cpu, f, lambda: False)() for f in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


def resolve_precision(precision: str, device: torch.device, name: str = "backbone") -> str:
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision.startswith("bf16") and device.type == "cpu" and not native_bf16(device):
        warnings.warn(f"backbone {name!r}: precision {precision} on a CPU without AMX or AVX512-BF16 is emulated and "
                      f"many times slower than fp32; precision: auto picks fp32 here", stacklevel=3)
    return precision


def resolve_device(device: str) -> torch.device:
    """``"cpu"`` (default) or ``"cuda"`` / ``"cuda:N"``; a CUDA device that is not available is a ConfigError."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ConfigError(f"device {device!r} is not a torch device ({e})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA device; use device: cpu")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"device must be 'cpu' or 'cuda[:N]', got {device!r}")
    return dev


def check_batch_size(batch_size: int) -> int:
    if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
        raise ConfigError(f"batch_size must be a positive integer, got {batch_size!r}")
    return batch_size


def resize_patches(images: Sequence[np.ndarray] | np.ndarray, size: int) -> np.ndarray:
    """Resize (squash, no crop, bilinear: what EfficientNet-Lite0's weights were trained with) each H×W×3 uint8
    image to size×size; returns N×size×size×3 uint8."""
    import cv2

    out = [im if im.shape[:2] == (size, size) else cv2.resize(im, (size, size), interpolation=cv2.INTER_LINEAR)
           for im in map(np.asarray, images)]
    return np.stack(out) if out else np.zeros((0, size, size, 3), np.uint8)


def check_patches(patches: np.ndarray, size: int, name: str) -> np.ndarray:
    """Validate N×S×S×3 uint8 (a single S×S×3 patch is accepted as N=1)."""
    patches = np.asarray(patches)
    if patches.ndim == 3:
        patches = patches[None]
    if patches.dtype != np.uint8:
        raise ValueError(f"backbone {name!r}: patches must be uint8 RGB, got dtype {patches.dtype}")
    if patches.ndim != 4 or patches.shape[1:] != (size, size, 3):
        raise ValueError(f"backbone {name!r}: patches must be N×{size}×{size}×3, got shape {patches.shape}")
    return patches


def file_identity(path: Path, label: str | None = None) -> str:
    """Weights identity for cache keys: ``<label or file name>:<size in bytes>``."""
    return f"{label or path.name}:{path.stat().st_size}"


def load_state_dict_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A local torch or ``.safetensors`` state dict, unwrapping ``{"state_dict": ...}`` / ``{"model": ...}``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"weights file {str(path)!r} does not exist")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file
            sd = load_file(str(path), device="cpu")
        else:
            sd = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a config problem for the user
        raise ConfigError(f"weights file {str(path)!r} cannot be read as a state dict: {type(e).__name__}: {e}") from None
    for k in ("state_dict", "model", "state_dict_ema"):
        if isinstance(sd, dict) and k in sd and isinstance(sd[k], dict):
            sd = sd[k]
            break
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ConfigError(f"weights file {str(path)!r} is not a state dict (name -> tensor)")
    return {k.removeprefix("module."): v for k, v in sd.items()}


def seeded_init(build: Callable[[], nn.Module], seed: int) -> nn.Module:
    """``build()`` seeded from ``seed``, the global RNG untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def _replace_child(root: nn.Module, qualname: str, new: nn.Module) -> None:
    parent_name, _, child = qualname.rpartition(".")
    setattr(root.get_submodule(parent_name), child, new)


def fold_batchnorm(model: nn.Module, example: torch.Tensor, tol: float = 1e-4) -> tuple[nn.Module, int]:
    """Fold eval-mode BatchNorm2d layers into the Conv2d that feeds them (found by tracing one forward of
    ``example``: a BN whose input is exactly a conv's output). Returns (model, number folded); the folded copy is
    kept only if its fp32 output matches (relative L2 < ``tol``). It matters for bf16 too: a bf16 BatchNorm
    carries its per-channel scale with 8-bit precision."""
    import copy

    if not any(isinstance(m, nn.BatchNorm2d) and m.track_running_stats for m in model.modules()):
        return model, 0
    model = model.eval()
    work = copy.deepcopy(model)
    names = {m: n for n, m in work.named_modules()}
    produced: dict[int, nn.Conv2d] = {}
    keep: list[torch.Tensor] = []
    pairs: list[tuple[nn.Conv2d, nn.BatchNorm2d]] = []

    def conv_hook(mod, _inp, out):
        keep.append(out)
        produced[id(out)] = mod

    def bn_hook(mod, inp):
        conv = produced.get(id(inp[0]))
        if conv is not None and conv.out_channels == mod.num_features and conv.groups >= 1:
            pairs.append((conv, mod))

    hooks = [m.register_forward_hook(conv_hook) for m in work.modules() if isinstance(m, nn.Conv2d)]
    hooks += [m.register_forward_pre_hook(bn_hook) for m in work.modules()
              if isinstance(m, nn.BatchNorm2d) and m.track_running_stats]
    try:
        with torch.inference_mode():
            ref = work(example)  # same weights as ``model``: the reference output
    finally:
        for h in hooks:
            h.remove()
        keep.clear()
    convs_seen = [c for c, _ in pairs]
    pairs = [(c, b) for c, b in pairs if convs_seen.count(c) == 1]  # a conv reused by several BNs: leave it
    with torch.no_grad():
        for conv, bn in pairs:
            scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps) if bn.affine else \
                1.0 / torch.sqrt(bn.running_var + bn.eps)
            shift = (bn.bias.detach() if bn.affine else 0.0) - bn.running_mean * scale
            w = conv.weight.detach() * scale.view(-1, 1, 1, 1)
            b = shift if conv.bias is None else conv.bias.detach() * scale + shift
            conv.weight = nn.Parameter(w, requires_grad=False)
            conv.bias = nn.Parameter(b.clone(), requires_grad=False)
            if type(bn) is nn.BatchNorm2d:
                _replace_child(work, names[bn], nn.Identity())
            elif hasattr(bn, "act") and hasattr(bn, "drop"):  # timm BatchNormAct2d: keep drop + activation
                _replace_child(work, names[bn], nn.Sequential(bn.drop, bn.act))
            else:  # unknown subclass: make the normalisation an exact identity
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0)
                bn.eps = 0.0
                if bn.affine:
                    bn.weight.fill_(1.0)
                    bn.bias.zero_()
        with torch.inference_mode():
            out = work(example)
    err = float(torch.linalg.vector_norm(out - ref) / torch.linalg.vector_norm(ref).clamp_min(1e-12))
    if not pairs or not err < tol:
        return model, 0
    return work, len(pairs)


class TorchBackbone(Backbone):
    """Base for torch backbones: subclasses build ``model`` and may override :meth:`_forward` (default
    ``model(x)``) to pick the feature layer. BatchNorms are folded at construction (``folded_bn`` of them)."""

    def __init__(self, model: nn.Module, *, name: str, input_size: int, feature_dim: int,
                 mean: Sequence[float], std: Sequence[float], weights: str,
                 precision: str = "fp32", batch_size: int = 32, device: str = "cpu") -> None:
        super().__init__()
        self.name = name
        self.input_size = int(input_size)
        self.feature_dim = int(feature_dim)
        self.batch_size = check_batch_size(batch_size)
        self.device = resolve_device(device)
        self.precision = resolve_precision(precision, self.device, name)
        self.weights = weights
        self.mean = tuple(float(m) for m in mean)
        self.std = tuple(float(s) for s in std)
        self._param_dtype = torch.bfloat16 if self.precision == "bf16" else torch.float32
        model = model.eval().requires_grad_(False)
        example = torch.rand(1, 3, self.input_size, self.input_size, generator=torch.Generator().manual_seed(0)) * 4 - 2
        model, self.folded_bn = fold_batchnorm(model, example)
        self.model = model.to(device=self.device, dtype=self._param_dtype, memory_format=torch.channels_last)
        # per-channel affine folded into one multiply-add on the uint8 input: (x/255 - mean) / std
        affine = ([1.0 / (255.0 * s) for s in self.std], [-m / s for m, s in zip(self.mean, self.std)])
        self._scale, self._shift = (torch.tensor(v, dtype=torch.float32).view(1, 3, 1, 1).to(self.device)
                                    for v in affine)

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)

    def preprocess(self, patches: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(patches)).to(self.device, non_blocking=True)
        x = x.permute(0, 3, 1, 2).float()          # NHWC memory viewed as NCHW = channels_last already
        x = x * self._scale + self._shift
        return x.to(dtype=self._param_dtype).contiguous(memory_format=torch.channels_last)

    def _autocast(self):
        if self.precision == "bf16-autocast":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    def run(self, patches: np.ndarray, forward: Callable[[torch.Tensor], torch.Tensor] | None = None) -> np.ndarray:
        """Batched ``forward`` (default the features) over ``patches``, float32; does not count ``forwards``."""
        patches = check_patches(patches, self.input_size, self.name)
        fwd = forward or self._forward
        outs = []
        with torch.inference_mode(), self._autocast():
            for i in range(0, len(patches), self.batch_size):
                y = fwd(self.preprocess(patches[i:i + self.batch_size]))
                outs.append(y.float().reshape(y.shape[0], -1).cpu().numpy())
        if not outs:
            return np.zeros((0, self.feature_dim), np.float32)
        return np.ascontiguousarray(np.concatenate(outs), dtype=np.float32)

    def __call__(self, patches: np.ndarray) -> np.ndarray:
        feats = self.run(patches)
        self.forwards += len(feats)
        return feats

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, "weights": self.weights, "precision": self.precision,
                "input_size": self.input_size, "feature_dim": self.feature_dim,
                "mean": list(self.mean), "std": list(self.std)}

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(name={self.name!r}, weights={self.weights!r}, precision={self.precision!r}, "
                f"input_size={self.input_size}, feature_dim={self.feature_dim}, device={str(self.device)!r})")

