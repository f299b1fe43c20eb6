"""``OnlinePredictor``: frame in -> action probabilities, finger forces and an early decision out, causally.

Per frame it runs the offline feature path of ``manipred.features.cache`` (tracker, crop, backbone, rounded to
the cache dtype) and the network's ``step`` with explicit recurrent state, so its outputs equal the offline ones
of the same checkpoint. The checkpoint holds the network, feature path, label space and tuned decision rule.
With ``label_space: object`` the sequence's ``object`` restricts the classes (without it all are allowed).
Baselines (svm, hmm) stream by predicting the growing prefix: O(t) per frame, not real time on long clips.
"""
from __future__ import annotations

import contextlib
import copy
import importlib
import inspect
import itertools
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from manipred.core import registry
from manipred.core.contract import FINGERS, SequencePrediction, split_class
from manipred.features.cache import CropConfig
from manipred.decision import UNTUNED_FALLBACK, DecisionRule, DecisionStream
from manipred.decision import build as build_decision
from manipred.core.errors import ConfigError, DataError, ManipredError
from manipred.evaluation.scores import entropy
from manipred.features.tracking.crop import crop_patch, crop_side


def _round(v, digits: int = 7) -> float | None:
    return None if v is None else round(float(v), digits)


@dataclass
class FramePrediction:
    """The streaming output for one frame. frame: index since ``reset``; time: seconds; entropy: nats; forces:
    the M finger forces (normalised [0,1] as trained) or None. The decision is sticky once reached; confidence /
    threshold: the rule's confidence at this frame and what it must reach. hand_visible: False once the tracker
    has had no hand for longer than its hold (the box then stays where the hand was last seen)."""

    frame: int
    time: float
    label: str
    probs: np.ndarray
    class_names: list[str]
    entropy: float
    forces: np.ndarray | None
    fingers: list[str]
    box: np.ndarray
    converged: bool
    decision_frame: int | None
    decision_label: str | None
    latency_ms: dict[str, float] = field(default_factory=dict)
    hand_visible: bool = True
    confidence: float | None = None
    threshold: float | None = None

    @property
    def probabilities(self) -> dict[str, float]:
        return {n: float(p) for n, p in zip(self.class_names, self.probs)}

    def top(self, n: int = 3) -> list[tuple[str, float]]:
        idx = np.argsort(-self.probs, kind="stable")[:n]
        return [(self.class_names[i], float(self.probs[i])) for i in idx]

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON record (the ``manipred stream`` line)."""
        return {"frame": int(self.frame), "time": _round(self.time, 6), "label": self.label,
                "probabilities": {n: _round(p) for n, p in zip(self.class_names, self.probs)},
                "entropy": _round(self.entropy),
                "forces": None if self.forces is None else {f: _round(v) for f, v in zip(self.fingers, self.forces)},
                "converged": bool(self.converged), "decision_frame": self.decision_frame,
                "decision_label": self.decision_label, "confidence": _round(self.confidence),
                "threshold": _round(self.threshold), "box": [_round(v, 3) for v in self.box],
                "hand_visible": bool(self.hand_visible),
                "latency_ms": {k: _round(v, 3) for k, v in self.latency_ms.items()}}


@contextlib.contextmanager
def _model_threads(threads: int | None):
    """The per-frame network step with ``threads`` intra-op threads and without oneDNN (CPU only): one frame is a
    few small matrix products, which cost more split over threads than not. The backbone keeps torch's count."""
    prev = torch.get_num_threads()
    mkldnn = bool(threads) and getattr(torch._C, "_get_mkldnn_enabled", lambda: False)()
    if threads and threads != prev:
        torch.set_num_threads(threads)
    if mkldnn:
        torch._C._set_mkldnn_enabled(False)
    try:
        yield
    finally:
        if mkldnn:
            torch._C._set_mkldnn_enabled(True)
        if torch.get_num_threads() != prev:
            torch.set_num_threads(prev)


class NetStepper:
    """A ``ManipulationNet`` run frame by frame with explicit recurrent state (``net.initial_state``/``net.step``).
    ``threads``: intra-op threads for the step (default 1, see ``_model_threads``; None: leave torch's)."""

    def __init__(self, net: torch.nn.Module, device: torch.device, threads: int | None = 1) -> None:
        self.net, self.device = net.eval(), device
        self.has_action, self.has_force = "action" in net.heads, "force" in net.heads
        self.threads = threads if device.type == "cpu" else None
        self.reset()

    def reset(self) -> None:
        self.state = self.net.initial_state(1, self.device)

    def step(self, feats: np.ndarray, class_mask: np.ndarray, n_classes: int) -> tuple[np.ndarray, np.ndarray | None]:
        with torch.inference_mode(), _model_threads(self.threads):
            x = torch.from_numpy(np.asarray(feats, np.float32).reshape(1, -1)).to(self.device)
            mask = torch.from_numpy(class_mask[None]).to(self.device)
            out, self.state = self.net.step(x, self.state, mask)
            probs = (torch.softmax(out["action"].float(), -1)[0].cpu().numpy().astype(np.float64) if self.has_action
                     else np.full(n_classes, 1.0 / n_classes))
            forces = out["force"][0].float().cpu().numpy().astype(np.float64) if self.has_force else None
        return probs, forces


class BaselineStepper:
    """A fitted svm/hmm baseline: its causal ``predict_frames`` over the growing prefix, last row (O(t)/frame)."""

    def __init__(self, model) -> None:
        self.model = model
        self.reset()

    def reset(self) -> None:
        self.feats: list[np.ndarray] = []

    def step(self, feats: np.ndarray, class_mask: np.ndarray, n_classes: int) -> tuple[np.ndarray, None]:
        self.feats.append(np.asarray(feats, np.float32).reshape(-1))
        probs = self.model.predict_frames(np.stack(self.feats), class_mask)[-1]
        return np.asarray(probs, dtype=np.float64), None


class OnlinePredictor:
    """Causal per-frame predictor: ``step(frame_bgr)`` -> ``FramePrediction``; ``reset()`` between sequences.
    Build it with :meth:`from_checkpoint`; the latency benchmark gives the parts directly."""

    def __init__(self, stepper, tracker, backbone, class_names: list[str], *, crop: CropConfig = CropConfig(),
                 fingers: list[str] | None = None, label_space: str = "all", feature_dtype: str = "float32",
                 decision: DecisionRule | None = None, fps: float = 30.0, input_dim: int | None = None) -> None:
        if label_space not in ("object", "all"):
            raise ConfigError(f"label_space {label_space!r}: expected 'object' or 'all'")
        self.stepper, self.tracker, self.backbone = stepper, tracker, backbone
        self.class_names, self.fingers = list(class_names), list(fingers or FINGERS)
        self.crop, self.label_space, self.feature_dtype = crop, label_space, np.dtype(feature_dtype)
        self.rule = decision if decision is not None else build_decision(UNTUNED_FALLBACK)
        self.decision: DecisionStream = self.rule.stream()
        self.fps, self.input_dim = float(fps), input_dim
        self.objects = sorted({split_class(n)[0] for n in self.class_names} - {""})
        self.object: str | None = None
        self.reset()

    @classmethod
    def from_checkpoint(cls, ckpt: str | Path, device: str = "cpu", precision: str | None = None,
                        tracker=None, backbone=None, decision=None, fps: float = 30.0) -> "OnlinePredictor":
        """Load a ``manipred fit`` checkpoint (``ManipulationModule`` or ``BaselineModule``). tracker, backbone,
        decision: a spec or a built object instead of the checkpoint's (the backbone must give the trained
        feature size; a decision spec gives every parameter). precision: the backbone's (torch backbones)."""
        from manipred.core.io import read_checkpoint
        from manipred.features.backbones.torch_common import resolve_device

        ckpt = Path(ckpt)
        raw = read_checkpoint(ckpt)
        dev = resolve_device(device)
        dm = dict(raw.get("datamodule_hyper_parameters") or {})
        if not dm:
            raise ConfigError(f"{ckpt}: has no datamodule hyperparameters (tracker/backbone/crop unknown)")
        dims = raw["manipred_dims"]
        module = load_module(ckpt, raw)
        tracker_obj = (tracker if _is_built(tracker)
                       else registry.build("tracker", tracker or dm.get("tracker", "camshift")))
        if _is_built(backbone) and precision is not None:
            raise ConfigError("precision given together with a built backbone object; set it on the backbone")
        backbone_obj = backbone if _is_built(backbone) else registry.build(
            "backbone", _backbone_spec(backbone or dm.get("backbone", "hog"), precision, device))
        if hasattr(module, "net"):
            stepper = NetStepper(module.net.to(dev), dev)
        elif getattr(module, "fitted", False):
            stepper = BaselineStepper(module.model)
        else:
            raise ConfigError(f"{ckpt}: neither a network nor a fitted baseline")
        if int(backbone_obj.feature_dim) != int(dims["input_dim"]):
            raise ConfigError(f"{ckpt}: the model expects {dims['input_dim']}-d features, backbone "
                              f"{getattr(backbone_obj, 'name', '?')!r} gives {backbone_obj.feature_dim}-d")
        return cls(stepper, tracker_obj, backbone_obj, list(dims["class_names"]),
                   crop=CropConfig(**(dm.get("crop") or {})), fingers=list(dims["fingers"]),
                   label_space=dm.get("label_space", "object"), feature_dtype=dm.get("cache_dtype", "float32"),
                   decision=checkpoint_decision(ckpt, raw, decision), fps=fps, input_dim=int(dims["input_dim"]))

    def reset(self, object: str | None = None) -> None:
        self.tracker.reset()
        self.stepper.reset()
        self.decision.reset()
        self.t = -1
        self.set_object(object)

    def set_object(self, object: str | None) -> None:
        if object is not None and self.objects and object not in self.objects:
            raise ConfigError(f"object {object!r} is not one of the model's objects ({', '.join(self.objects)})")
        self.object = object
        restrict = object is not None and self.label_space == "object"
        self.class_mask = np.array([not restrict or split_class(c)[0] == object for c in self.class_names], bool)

    def features(self, frame_bgr: np.ndarray, hint=None) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """Track + crop + backbone for one frame (the offline cache's path): (features D, box, stage ms)."""
        t0 = time.perf_counter()
        box = self.tracker.step(frame_bgr, None if hint is None else np.asarray(hint, np.float64))
        self.hand_visible = bool(getattr(self.tracker, "hand_visible", True))
        t1 = time.perf_counter()  # the crop uses the tracker's own box (a float32 copy could round differently)
        patch = crop_patch(frame_bgr, box, crop_side(box, self.crop.side, self.crop.scale), self.backbone.input_size)
        t2 = time.perf_counter()
        feats = np.asarray(self.backbone(patch[None]), dtype=np.float32)[0]
        if self.feature_dtype != np.float32:
            feats = feats.astype(self.feature_dtype).astype(np.float32)  # what the cache stores
        t3 = time.perf_counter()
        if not np.isfinite(feats).all():
            raise DataError(f"backbone {getattr(self.backbone, 'name', '?')!r} produced NaN/inf features at "
                            f"frame {self.t + 1}")
        lat = {"track": (t1 - t0) * 1e3, "crop": (t2 - t1) * 1e3, "backbone": (t3 - t2) * 1e3}
        return feats, np.asarray(box, dtype=np.float32), lat

    def step(self, frame_bgr: np.ndarray, hint=None, object: str | None = None,
             time_s: float | None = None) -> FramePrediction:
        """Process the next frame (BGR uint8 H×W×3). ``hint``: a box for the tracker (the dataset's box; the
        camshift tracker uses the first one). ``object``: restrict classes to that object's actions (kept for
        the following frames). ``time_s``: the frame's time (default frame / fps)."""
        t_start = time.perf_counter()
        if object is not None and object != self.object:
            self.set_object(object)
        frame_bgr = np.asarray(frame_bgr)
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or frame_bgr.dtype != np.uint8:
            raise DataError(f"expected a BGR uint8 H×W×3 frame, got {frame_bgr.dtype} {frame_bgr.shape}")
        feats, box, lat = self.features(frame_bgr, hint)
        self.t += 1
        t3 = time.perf_counter()
        probs, forces = self.stepper.step(feats, self.class_mask, len(self.class_names))
        lat["model"] = (time.perf_counter() - t3) * 1e3
        dec = self.decision
        dec.update(probs)
        lat["total"] = (time.perf_counter() - t_start) * 1e3
        dl = dec.decision_label
        return FramePrediction(
            frame=self.t, time=self.t / self.fps if time_s is None else float(time_s),
            label=self.class_names[int(np.argmax(probs))], probs=probs, class_names=self.class_names,
            entropy=float(entropy(probs[None])[0]), forces=forces, fingers=self.fingers, box=box,
            converged=dec.converged, decision_frame=dec.frame,
            decision_label=None if dl is None else self.class_names[dl], latency_ms=lat,
            hand_visible=self.hand_visible, confidence=dec.conf, threshold=dec.threshold)

    def predict_video(self, path: str | Path, boxes=None, object: str | None = None, seq_id: str | None = None,
                      max_frames: int | None = None, fps: float | None = None) -> SequencePrediction:
        """Stream a whole video file (or frame folder) and return its ``SequencePrediction`` (target unknown).
        ``boxes``: per-frame hint boxes (T×4), e.g. ``read_boxes(record)``."""
        from manipred.data.video import iter_frames

        self.reset(object)
        hints = None if boxes is None else np.asarray(boxes, np.float64)
        steps = [self.step(frame, None if hints is None or t >= len(hints) else hints[t])
                 for t, frame in enumerate(itertools.islice(iter_frames(path, fps=fps or self.fps), max_frames))]
        forces = [p.forces for p in steps if p.forces is not None]
        return SequencePrediction(
            seq_id=seq_id or Path(path).stem, probs=np.stack([p.probs for p in steps]), target=-1,
            class_names=self.class_names, forces=np.stack(forces) if forces else None,
            meta={"source": str(path), "object": object, "decision_frame": self.decision.frame,
                  "boxes": np.stack([p.box for p in steps]).tolist()})


def _is_built(x) -> bool:
    return x is not None and not isinstance(x, (str, dict))


def _backbone_spec(spec, precision: str | None, device: str):
    """The checkpoint's backbone spec with ``precision``/``device`` set where the backbone accepts them."""
    spec = {"name": spec} if isinstance(spec, str) else copy.deepcopy(dict(spec))
    factory, kwargs, label = registry.split_spec("backbone", spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    args = spec.setdefault("init_args", {}) if "class_path" in spec else spec
    if precision is not None:
        if "precision" not in params:
            raise ConfigError(f"backbone {label!r} has no precision setting (precision is for torch backbones)")
        args["precision"] = precision
    if "device" in params:
        args["device"] = device
    return spec


def load_module(ckpt: Path, raw: dict):
    """The Lightning module of a manipred checkpoint (ManipulationModule or BaselineModule), in eval mode."""
    hp = raw.get("hyper_parameters") or {}
    path = hp.get("_class_path")
    if path:
        mod, _, attr = str(path).rpartition(".")
        try:
            cls = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError, ValueError) as e:
            raise ConfigError(f"{ckpt}: model class {path!r} cannot be imported ({e})") from None
    elif "baseline" in hp:
        from manipred.models.baselines.module import BaselineModule as cls
    else:
        from manipred.models.module import ManipulationModule as cls
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            module = cls.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
        except ManipredError as e:
            if str(e).startswith("unknown "):  # a component from a plugin
                raise ConfigError(f"{ckpt}: the model needs a component that is not registered: {e}; "
                                  "load the plugin that registers it with --plugins PATH") from None
            raise
        except Exception as e:  # noqa: BLE001
            raise ConfigError(f"{ckpt}: cannot rebuild the model ({type(e).__name__}: {e})") from None
    return module.eval()


def checkpoint_decision(ckpt: Path, raw: dict, override=None) -> DecisionRule:
    """``override`` (a spec or a built rule, every parameter given), else the rule ``manipred fit`` tuned and stored
    in the checkpoint (``manipred_decision``), else (a checkpoint from before decision rules) the untuned rule."""
    if isinstance(override, DecisionRule):
        rule = override
    elif override is not None:
        rule = build_decision(override)
    else:
        rec = raw.get("manipred_decision")
        if rec is not None and not (isinstance(rec, dict) and isinstance(rec.get("rule"), dict)):
            raise ConfigError(f"{ckpt}: manipred_decision is not a decision record ({{rule: {{name: ...}}}})")
        rule = build_decision(rec["rule"] if rec else UNTUNED_FALLBACK)
    rule.check_ready()
    return rule
