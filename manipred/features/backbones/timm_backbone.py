"""Any timm model as a backbone: pooled features (``num_classes=0``), weights from disk only: ``weights_path``
or an already populated Hugging Face / torch hub cache. timm is always handed the local file
(``pretrained_cfg_overlay``), so it never tries the network. Preprocessing follows the pretrained config.
"""
from __future__ import annotations

import difflib
from pathlib import Path

import torch

from manipred.features.backbones.torch_common import (IMAGENET_MEAN, IMAGENET_STD, TorchBackbone, file_identity,
                                             Precision, load_state_dict_file, seeded_init)
from manipred.core.errors import ConfigError
from manipred.core.registry import register

HF_FILENAMES = ("model.safetensors", "pytorch_model.bin")


def _pretrained_cfg(model: str):
    from timm.models import get_pretrained_cfg

    try:
        return get_pretrained_cfg(model)
    except Exception:  # noqa: BLE001 - unknown tag etc.: treat as no config
        return None


def check_model_name(model: str) -> None:
    import timm

    if not isinstance(model, str) or not model:
        raise ConfigError(f"timm backbone: model must be a timm model name, got {model!r}")
    if ":" in model:
        raise ConfigError(f"timm backbone: model {model!r}: hub prefixes (hf-hub:, local-dir:) are not supported "
                          "offline; give a timm model name and weights_path")
    if not timm.is_model(model):
        names = timm.list_models() + timm.list_models(pretrained=True)
        close = difflib.get_close_matches(model, names, n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise ConfigError(f"timm backbone: unknown timm model {model!r}{hint} (see timm.list_models())")


def find_cached_weights(model: str, hf_cache_dir: str | Path | None = None) -> tuple[Path, str]:
    """(path, identity label) of a cached pretrained file for ``model``: the Hugging Face cache
    (``try_to_load_from_cache`` never connects), then the torch hub cache."""
    cfg = _pretrained_cfg(model)
    looked = []
    if cfg is not None and cfg.hf_hub_id:
        from huggingface_hub import try_to_load_from_cache

        for fname in ((cfg.hf_hub_filename,) if cfg.hf_hub_filename else HF_FILENAMES):
            try:
                hit = try_to_load_from_cache(cfg.hf_hub_id, fname, cache_dir=hf_cache_dir)
            except Exception:  # noqa: BLE001 - malformed cache: treat as a miss
                hit = None
            if isinstance(hit, str) and Path(hit).is_file():
                return Path(hit), f"{cfg.hf_hub_id}/{fname}"
            looked.append(f"Hugging Face cache: {cfg.hf_hub_id}/{fname}")
    if cfg is not None and cfg.url:
        fname = Path(cfg.url.split("?")[0]).name
        path = Path(torch.hub.get_dir()) / "checkpoints" / fname
        if path.is_file():
            return path, fname
        looked.append(f"torch hub cache: {path}")
    where = "; ".join(looked) or "this model has no pretrained config in timm"
    raise ConfigError(f"timm backbone: no local weights for {model!r} (looked in: {where}); pass weights_path: "
                      "/path/to/weights (.pth/.safetensors), or use pretrained: false (no downloads are made)")


def load_timm_weights(model: str, path: Path, has_cfg: bool = True):
    """``model`` without classifier, the weights in ``path`` loaded strictly: through timm's loader (whose
    ``filter_fn`` converts original checkpoints) with the classifier, removed after, since with ``num_classes=0``
    timm loads non-strictly and would accept a wrong file; else as a headless timm state dict."""
    import timm

    first: Exception | None = None
    if has_cfg:
        try:
            net = timm.create_model(model, pretrained=True, pretrained_cfg_overlay={"file": str(path), "source": None})
            net.reset_classifier(0)
            return net
        except Exception as e:  # noqa: BLE001 - reported below if the headless attempt fails too
            first = e
    sd = load_state_dict_file(path)
    net = timm.create_model(model, pretrained=False, num_classes=0)
    try:
        net.load_state_dict(sd, strict=True)
    except Exception as e:  # noqa: BLE001
        why = first or e
        raise ConfigError(f"timm backbone {model!r}: cannot load weights {str(path)!r}: "
                          f"{type(why).__name__}: {' '.join(str(why).split())[:300]}") from None
    return net


@register("backbone", "timm")
class TimmBackbone(TorchBackbone):
    """Any timm model (``model``: a timm name), pooled features; weights from weights_path or a local cache only.

    input_size: default from the model's pretrained config (else 224).
    """

    def __init__(self, model: str, pretrained: bool = True, weights_path: str | None = None,
                 input_size: int | None = None, precision: Precision = "fp32", batch_size: int = 32,
                 device: str = "cpu", seed: int = 0, hf_cache_dir: str | None = None) -> None:
        import timm

        check_model_name(model)
        cfg = _pretrained_cfg(model)
        cfg_size = int(cfg.input_size[-1]) if cfg is not None and cfg.input_size else 224
        size = cfg_size if input_size is None else input_size
        if not isinstance(size, int) or size < 16:
            raise ConfigError(f"timm backbone {model!r}: input_size must be an integer >= 16, got {size!r}")
        if cfg is not None and cfg.fixed_input_size and size != cfg_size:
            raise ConfigError(f"timm backbone {model!r} has a fixed input size {cfg_size}, got input_size {size}")
        mean = tuple(cfg.mean) if cfg is not None and cfg.mean else IMAGENET_MEAN
        std = tuple(cfg.std) if cfg is not None and cfg.std else IMAGENET_STD
        if len(mean) != 3 or len(std) != 3:
            raise ConfigError(f"timm backbone {model!r}: only 3-channel (RGB) models are supported")
        if pretrained:
            if weights_path is not None:
                path = Path(weights_path).expanduser()
                if not path.is_file():
                    raise ConfigError(f"timm backbone {model!r}: weights_path {str(path)!r} does not exist")
                label = None
            else:
                path, label = find_cached_weights(model, hf_cache_dir=hf_cache_dir)
            net = load_timm_weights(model, path, has_cfg=cfg is not None)
            weights = file_identity(path, label)
        else:
            if weights_path is not None:
                raise ConfigError(f"timm backbone {model!r}: weights_path given with pretrained: false; drop one")
            net = seeded_init(lambda: timm.create_model(model, pretrained=False, num_classes=0), seed)
            weights = f"random:seed={seed}"
        dim = getattr(net, "head_hidden_size", None) or net.num_features
        self.model_name = model
        super().__init__(net, name=f"timm/{model}", input_size=size, feature_dim=int(dim), mean=mean, std=std,
                         weights=weights, precision=precision, batch_size=batch_size, device=device)
