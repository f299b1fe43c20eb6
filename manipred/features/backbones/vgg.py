"""VGG16 fc7 features (the paper's backbone): torchvision's ``vgg16`` with the ImageNet IMAGENET1K_V1 weights,
read from disk only (``weights_path``, else the torch hub cache), never downloaded.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from manipred.features.backbones.torch_common import (IMAGENET_MEAN, IMAGENET_STD, TorchBackbone, file_identity,
                                             Precision, load_state_dict_file, seeded_init)
from manipred.core.errors import ConfigError
from manipred.core.registry import register

VGG16_FILE = "vgg16-397923af.pth"
VGG16_URL = f"https://download.pytorch.org/models/{VGG16_FILE}"
FEATURE_DIM = 4096


def resolve_vgg16_weights(weights_path: str | None) -> Path:
    if weights_path is not None:
        path = Path(weights_path).expanduser()
        if not path.is_file():
            raise ConfigError(f"vgg16: weights_path {str(path)!r} does not exist (expected a torchvision VGG16 "
                              f"state dict such as {VGG16_FILE}, from {VGG16_URL})")
        return path
    path = Path(torch.hub.get_dir()) / "checkpoints" / VGG16_FILE  # where torchvision's downloader puts it
    if not path.is_file():
        raise ConfigError(f"vgg16: no pretrained weights found; put {VGG16_FILE} (from {VGG16_URL}) at {str(path)!r} "
                          f"or pass weights_path: /path/to/{VGG16_FILE}, or use pretrained: false for random init")
    return path


class _Fc7(nn.Module):
    """VGG16 up to fc7 + ReLU (non-negative features; dropout is inactive in eval)."""

    def __init__(self, vgg: nn.Module) -> None:
        super().__init__()
        self.features, self.avgpool = vgg.features, vgg.avgpool
        self.fc7 = vgg.classifier[:5]  # Linear(25088,4096), ReLU, Dropout, Linear(4096,4096), ReLU

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc7(torch.flatten(self.avgpool(self.features(x)), 1))


@register("backbone", "vgg16")
class VGG16(TorchBackbone):
    """torchvision VGG16, fc7 features (4096-d, after ReLU), as in the paper; weights from disk only."""

    def __init__(self, pretrained: bool = True, weights_path: str | None = None, precision: Precision = "fp32",
                 batch_size: int = 32, device: str = "cpu", seed: int = 0) -> None:
        from torchvision.models import vgg16

        if pretrained:
            path = resolve_vgg16_weights(weights_path)
            sd = load_state_dict_file(path)
            with torch.device("meta"):  # no wasted random init of 138M parameters
                model = vgg16(weights=None)
            try:
                model.load_state_dict(sd, strict=True, assign=True)
            except RuntimeError as e:
                first = str(e).strip().splitlines()
                raise ConfigError(f"vgg16: {str(path)!r} is not a torchvision VGG16 state dict "
                                  f"({' '.join(first[1:2] or first[:1]).strip()[:300]})") from None
            weights = file_identity(path)
        else:
            if weights_path is not None:
                raise ConfigError("vgg16: weights_path given with pretrained: false; drop one of them")
            model = seeded_init(lambda: vgg16(weights=None), seed)
            weights = f"random:seed={seed}"
        super().__init__(_Fc7(model), name="vgg16", input_size=224, feature_dim=FEATURE_DIM,
                         mean=IMAGENET_MEAN, std=IMAGENET_STD, weights=weights, precision=precision,
                         batch_size=batch_size, device=device)
