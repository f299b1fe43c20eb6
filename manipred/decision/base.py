"""The decision-rule contract: one sequence's causal per-frame probabilities (T×C) in, (frame, label) out.

Every rule is a *confidence streak*: it commits at the first valid frame where the argmax label has been the
same, with confidence ``>= threshold``, over the last ``k`` valid frames, once ``min_frames`` frames were seen
(in frames: streaming does not know T). Rules differ only in the confidence and its tuning. Online
(``stream()``) and offline (``decide``) share ``DecisionStream.advance``, so they agree by construction. Invalid
frames neither extend nor break a streak. ``temperature`` (``p_T ∝ p^(1/T)``) changes when, never what.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from manipred.core.errors import ConfigError


@dataclass(frozen=True)
class Decision:
    """``frame`` (None: never committed) and ``label`` (if never committed, the last valid frame's argmax or None)."""

    frame: int | None
    label: int | None


def scale_temperature(probs: np.ndarray, temperature: float) -> np.ndarray:
    """Rows ``∝ p^(1/T)`` (softmax of log p / T), zeros kept; ``T == 1`` returns the input unchanged."""
    probs = np.asarray(probs, dtype=np.float64)
    if temperature == 1.0:
        return probs
    logp = np.where(probs > 0, np.log(np.where(probs > 0, probs, 1.0)), -np.inf) / temperature
    m = logp.max(-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    e = np.where(np.isfinite(logp), np.exp(logp - m), 0.0)
    s = e.sum(-1, keepdims=True)
    return e / np.where(s > 0, s, 1.0)


def _check_int(name: str, v: Any, low: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise ConfigError(f"decision rule: {name} must be an integer >= {low}, got {v!r}")
    return int(v)


def _check_float(name: str, v: Any, low: float = -math.inf, high: float = math.inf) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"decision rule: {name} must be a number, got {v!r}") from None
    if not low <= f <= high:  # NaN fails it too
        raise ConfigError(f"decision rule: {name} must be in [{low}, {high}], got {v!r}")
    return f


class DecisionRule:
    """Base of the registered ``decision`` rules. Subclasses set ``name``, ``tunable`` (what the tuner searches
    when left None), ``curve_param`` (what the accuracy–earliness curve sweeps), ``max_threshold`` and implement
    ``confidence``, ``params`` and ``candidates``; a rule with a learnt part (``teaser``) also ``fit``."""

    name = "?"
    tunable: tuple[str, ...] = ()
    curve_param = "threshold"
    max_threshold = 1.01  # above every confidence: never commit, decide on the last frame

    def __init__(self, k: int | None, threshold: float | None, temperature: float = 1.0,
                 min_frames: int | None = 0) -> None:
        self.k = None if k is None else _check_int("k", k)
        self.threshold = None if threshold is None else _check_float("threshold", threshold, 0.0, self.max_threshold)
        self.temperature = _check_float("temperature", temperature, 1e-3, 1e3)
        if min_frames is None and k is not None and threshold is not None:
            min_frames = 0  # a spec from before the time gate (e.g. an old checkpoint): no gate
        self.min_frames = None if min_frames is None else _check_int("min_frames", min_frames, 0)

    def confidence(self, probs: np.ndarray, t0: int = 0) -> np.ndarray:
        """Confidence of rows ``probs`` (n×C, already temperature-scaled) that are frames ``t0 .. t0+n-1``."""
        raise NotImplementedError

    def scores(self, probs: np.ndarray, t0: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(argmax label, confidence) per row; causal: row i uses only row i (and its frame index)."""
        probs = np.asarray(probs, dtype=np.float64)
        if probs.ndim != 2:
            raise ConfigError(f"decision rule {self.name}: probabilities must be T×C, got shape {probs.shape}")
        if not len(probs):
            return np.zeros(0, int), np.zeros(0)
        return probs.argmax(1), self.confidence(scale_temperature(probs, self.temperature), t0)

    def stream(self) -> "DecisionStream":
        self.check_ready()
        return DecisionStream(self)

    def decide(self, probs: np.ndarray, mask: np.ndarray | None = None) -> Decision:
        """The decision for one whole sequence: every row fed to a fresh ``stream()``."""
        s = self.stream()
        labels, conf = self.scores(probs)
        valid = np.ones(len(labels), bool) if mask is None else np.asarray(mask, bool)
        for t in range(len(labels)):
            if s.advance(int(labels[t]), float(conf[t]), bool(valid[t])):
                break
        return s.result()

    def params(self) -> dict[str, Any]:
        """Every parameter as plain JSON (what the checkpoint stores; ``build`` takes it back)."""
        return {"k": self.k, "threshold": self.threshold, "temperature": self.temperature,
                "min_frames": self.min_frames}

    def spec(self) -> dict[str, Any]:
        return {"name": self.name, **self.params()}

    def with_params(self, **changes: Any) -> "DecisionRule":
        return type(self)(**{**self.params(), **changes})

    @property
    def needs_tuning(self) -> bool:
        return any(getattr(self, p) is None for p in self.tunable)

    def check_ready(self) -> None:
        missing = [p for p in self.tunable if getattr(self, p) is None]
        if missing:
            raise ConfigError(f"decision rule {self.name!r}: {', '.join(missing)} not set and not tuned yet "
                              f"(give them, or let `manipred fit` tune them on the training fold)")

    def fit(self, preds: list) -> "DecisionRule":
        """Fit a learnt part on tuning predictions (``SequencePrediction`` list); default: nothing to fit."""
        return self

    def candidates(self, preds: list) -> list[dict[str, Any]]:
        """Parameter settings the tuner tries (only the ones left ``None``), in a fixed order."""
        return [{}]

    def curve_values(self) -> list[float]:
        """Values of ``curve_param`` the accuracy–earliness curve sweeps (display only)."""
        return [round(x, 4) for x in np.linspace(0.0, 1.0, 21)]

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items() if not isinstance(v, (list, dict)))
        return f"{type(self).__name__}({args})"


class DecisionStream:
    """One rule on one sequence, a frame per ``update``: ``t`` (frames fed), ``conf`` (the last valid frame's
    confidence, also after the decision, for display), ``frame``/``decision_label`` (None until committed)."""

    def __init__(self, rule: DecisionRule) -> None:
        self.rule = rule
        self.k, self.threshold, self.min_frames = int(rule.k), float(rule.threshold), int(rule.min_frames)
        self.reset()

    def reset(self) -> None:
        """Back to before the first frame (a new sequence)."""
        self.t, self.run, self.last = -1, 0, -1
        self.frame = self.decision_label = self.last_valid_label = self.conf = None

    @property
    def converged(self) -> bool:
        return self.frame is not None

    def update(self, probs: np.ndarray, valid: bool = True) -> bool:
        """Feed the next frame's C probabilities; returns ``converged``."""
        row = np.asarray(probs, dtype=np.float64).reshape(1, -1)
        labels, conf = self.rule.scores(row, t0=self.t + 1)
        return self.advance(int(labels[0]), float(conf[0]), bool(valid))

    def advance(self, label: int, conf: float, valid: bool = True) -> bool:
        """The streak step shared by ``update`` and ``DecisionRule.decide``."""
        self.t += 1
        if not valid:
            return self.converged
        self.conf, self.last_valid_label = conf, label
        if self.frame is not None:
            return True
        if conf >= self.threshold:
            self.run = self.run + 1 if label == self.last else 1
            self.last = label
        else:
            self.run, self.last = 0, -1
        if self.run >= self.k and self.t + 1 >= self.min_frames:
            self.frame, self.decision_label = self.t, label
        return self.converged

    def result(self) -> Decision:
        return Decision(self.frame, self.last_valid_label if self.frame is None else self.decision_label)
