"""ONNX export of the streaming model: the per-frame step with explicit recurrent state.

Graph (batch B dynamic; D features, C classes, M fingers): inputs ``x`` B×D float32 (raw backbone features: the
input normalisation is in the graph), ``class_mask`` B×C bool (True = allowed), then the state ``<name>_in``;
outputs ``probs`` B×C (softmax, masked classes 0) with an action head, ``forces`` B×M with a force head, then the
new state ``<name>_out`` (fed back at t+1). Each encoder declares its fixed-shape state (``export_state``; zeros
start a sequence); a V+F model's force stage's state comes first, prefixed ``force_stage.``. The ``manipred``
metadata entry is JSON with the class names, fingers, state, tracker/backbone/crop specs and the tuned decision
rule, so a runtime can rebuild the feature path and the decision. Baselines (svm, hmm) cannot be exported.
"""
from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from manipred.core.errors import ConfigError
from manipred.core.io import atomic_path
from manipred.models.network import append_forces


def state_spec(encoder: nn.Module) -> list[tuple[str, tuple]]:
    """[(name, shape with 'B' for the batch)] of an encoder's exported state, as the encoder declares it."""
    if not hasattr(encoder, "export_state"):
        raise ConfigError(f"ONNX export: encoder {type(encoder).__name__} is not a manipred Encoder")
    return encoder.export_state()


def initial_state(encoder: nn.Module, batch: int = 1) -> list[np.ndarray]:
    return [np.zeros([batch if d == "B" else d for d in shape], np.float32) for _, shape in state_spec(encoder)]


class _NetStep(nn.Module):
    """``ManipulationNet.step`` with fixed-shape, flat state: (x, class_mask, state list) -> (outputs, new state).
    Mirrors the net's own composition: its force stage (if any) first, ``net.inputs`` appending the forces."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.stage = _NetStep(net.force_stage) if getattr(net, "force_stage", None) is not None else None

    def state_names(self) -> list[tuple[str, tuple]]:
        pre = [(f"force_stage.{n}", s) for n, s in self.stage.state_names()] if self.stage is not None else []
        return pre + state_spec(self.net.encoder)

    def forward(self, x: torch.Tensor, class_mask: torch.Tensor | None, state: list[torch.Tensor]):
        new_state: list[torch.Tensor] = []
        norm = getattr(self.net, "norm", None)
        h_in = x if norm is None else norm(x)
        if self.stage is not None:
            n = len(self.stage.state_names())
            stage_out, new_state = self.stage(x, None, state[:n])
            state, h_in = state[n:], append_forces(h_in, stage_out["force"])
        h, enc_state = self.net.encoder.export_step(h_in, state)
        out = {name: head(h[:, None], class_mask)[:, 0] for name, head in self.net.heads.items()}
        return out, new_state + enc_state


class StreamingStep(_NetStep):
    """(x, class_mask, *state) -> (probs?, forces?, *new_state): the exported graph's module."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__(net.eval())
        self.has_action, self.has_force = "action" in net.heads, "force" in net.heads
        if not (self.has_action or self.has_force):
            raise ConfigError("ONNX export: the model has neither an action nor a force head")

    def output_names(self) -> list[str]:
        return (["probs"] if self.has_action else []) + (["forces"] if self.has_force else [])

    def forward(self, x: torch.Tensor, class_mask: torch.Tensor, *state: torch.Tensor):
        out, new_state = super().forward(x, class_mask, list(state))
        probs = [torch.softmax(out["action"], -1)] if self.has_action else []
        return (*probs, *([out["force"]] if self.has_force else []), *new_state)


def require_onnx() -> None:
    """The ``onnx`` package is an optional extra: without it, one line naming the extra."""
    import importlib.util

    if importlib.util.find_spec("onnx") is None:
        raise ConfigError("ONNX export needs the onnx package: pip install 'manipred[onnx]' (or pip install onnx)")


def export_onnx(ckpt: str | Path, out: str | Path, opset: int = 17) -> dict:
    """Export the streaming step of a ``ManipulationModule`` checkpoint to ``out``; returns the stored metadata."""
    require_onnx()
    from manipred.core.io import read_checkpoint
    from manipred.apps.online.predictor import checkpoint_decision, load_module

    ckpt, out = Path(ckpt), Path(out)
    raw = read_checkpoint(ckpt)
    module = load_module(ckpt, raw)
    if not hasattr(module, "net"):
        raise ConfigError(f"{ckpt}: only neural models can be exported to ONNX (this is a baseline)")
    dims, dm = raw["manipred_dims"], dict(raw.get("datamodule_hyper_parameters") or {})
    meta = {"class_names": list(dims["class_names"]), "fingers": list(dims["fingers"]),
            "tracker": dm.get("tracker"), "backbone": dm.get("backbone"), "crop": dm.get("crop"),
            "cache_dtype": dm.get("cache_dtype", "float32"), "label_space": dm.get("label_space", "object"),
            "decision": checkpoint_decision(ckpt, raw).spec()}
    return export_step(module.net, out, int(dims["input_dim"]), len(dims["class_names"]), meta=meta, opset=opset)


def export_step(net: nn.Module, out: str | Path, feature_dim: int, n_classes: int, meta: dict | None = None,
                opset: int = 17) -> dict:
    """Export ``StreamingStep(net)`` to ``out`` atomically (temp file + rename); returns the metadata."""
    require_onnx()
    import onnx

    net = copy.deepcopy(net).float().cpu()  # the caller's module is left where it is
    model = StreamingStep(net)
    D, C = int(feature_dim), int(n_classes)
    states = model.state_names()
    x, mask = torch.zeros(1, D), torch.ones(1, C, dtype=torch.bool)
    st = [torch.zeros([1 if d == "B" else d for d in shape]) for _, shape in states]
    in_names = ["x", "class_mask"] + [f"{n}_in" for n, _ in states]
    out_names = model.output_names() + [f"{n}_out" for n, _ in states]
    dyn = {**{name: {0: "B"} for name in ["x", "class_mask", *model.output_names()]},
           **{f"{n}_{io}": {shape.index("B"): "B"} for n, shape in states for io in ("in", "out")}}
    meta = {"format": "manipred-streaming-step/1", "feature_dim": D, "n_classes": C, "inputs": in_names,
            "outputs": out_names, "state": [{"name": n, "shape": list(s)} for n, s in states],
            "encoder": type(net.encoder).__name__, **(meta or {})}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with atomic_path(out, suffix=".onnx") as tmp:
            with torch.no_grad():
                torch.onnx.export(model, (x, mask, *st), str(tmp), dynamo=False, opset_version=opset,
                                  input_names=in_names, output_names=out_names, dynamic_axes=dyn)
            proto = onnx.load(str(tmp))
            entry = proto.metadata_props.add()
            entry.key, entry.value = "manipred", json.dumps(meta, default=str)
            onnx.checker.check_model(proto)
            onnx.save(proto, str(tmp))
    return meta
