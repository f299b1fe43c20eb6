"""HOG features (OpenCV ``cv2.HOGDescriptor``) on the grey patch: the fast, weight-free backbone, with
``D = ((S - block)/stride + 1)² × (block/cell)² × bins`` (1764 with the defaults, OpenCV's, at S = 64).
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from manipred.features.backbones.base import Backbone
from manipred.features.backbones.torch_common import check_patches
from manipred.core.errors import ConfigError
from manipred.core.registry import register


@register("backbone", "hog")
class HOG(Backbone):
    """OpenCV HOG on the grey patch (default 64×64 window, 16/8/8 block/stride/cell, 9 bins = 1764-d).

    input_size: patch side = HOG window. signed: signed gradients (0-360°) instead of unsigned (0-180°).
    """

    def __init__(self, input_size: int = 64, block: int = 16, stride: int = 8, cell: int = 8, bins: int = 9,
                 signed: bool = False) -> None:
        super().__init__()
        self.name = "hog"
        for n, v in (("input_size", input_size), ("block", block), ("stride", stride), ("cell", cell), ("bins", bins)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"hog: {n} must be a positive integer, got {v!r}")
        if block > input_size or (input_size - block) % stride:
            raise ConfigError(f"hog: (input_size - block) must be a non-negative multiple of stride, got "
                              f"input_size={input_size}, block={block}, stride={stride}")
        if block % cell:
            raise ConfigError(f"hog: block ({block}) must be a multiple of cell ({cell})")
        self.input_size, self.block, self.stride, self.cell, self.bins = input_size, block, stride, cell, bins
        self.signed = bool(signed)
        self._hog = cv2.HOGDescriptor((input_size, input_size), (block, block), (stride, stride), (cell, cell),
                                      bins, 1, -1.0, cv2.HOGDESCRIPTOR_L2HYS, 0.2, False,
                                      cv2.HOGDESCRIPTOR_DEFAULT_NLEVELS, self.signed)
        self.feature_dim = int(self._hog.getDescriptorSize())

    def __call__(self, patches: np.ndarray) -> np.ndarray:
        patches = check_patches(patches, self.input_size, self.name)
        out = np.empty((len(patches), self.feature_dim), np.float32)
        for i, p in enumerate(patches):
            out[i] = self._hog.compute(cv2.cvtColor(p, cv2.COLOR_RGB2GRAY)).reshape(-1)
        self.forwards += len(patches)
        return out

    def cache_key(self) -> dict[str, Any]:
        return {"name": self.name, "input_size": self.input_size, "block": self.block, "stride": self.stride,
                "cell": self.cell, "bins": self.bins, "signed": self.signed, "norm": "L2Hys",
                "feature_dim": self.feature_dim}
