"""Decision outcomes of a rule over many sequences, the one definition for the tuner and the evaluator: right when
``class_names[label] == class_names[target]``; earliness ``(frame + 1) / T``, 1.0 when never committed (then
scored with the last valid frame's label); ``hm`` the harmonic mean of accuracy and 1 − earliness. Only labelled
sequences with a valid frame count (``scorable``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipred.decision.base import DecisionRule


@dataclass(frozen=True)
class Outcome:
    frame: int | None
    label: int | None
    correct: bool
    earliness: float


def scorable(preds: list) -> list:
    return [p for p in preds if 0 <= p.target < len(p.class_names) and p.mask.any()]


def outcome(p, frame: int | None, label: int | None) -> Outcome:
    names = p.class_names
    ok = label is not None and names[label] == names[p.target]
    return Outcome(frame, label, bool(ok), 1.0 if frame is None else (frame + 1) / p.n_frames)


def outcomes(rule: DecisionRule, preds: list) -> list[Outcome]:
    return [outcome(p, d.frame, d.label) for p in preds for d in [rule.decide(p.probs, p.mask)]]


def hm(acc: float | None, earliness: float | None) -> float | None:
    if acc is None or earliness is None:
        return None
    b = 1.0 - earliness
    return 0.0 if acc + b == 0 else 2 * acc * b / (acc + b)


def summary(outs: list[Outcome]) -> dict:
    if not outs:
        return {"acc": None, "earliness": None, "hm": None, "fraction_decided": None, "n_sequences": 0}
    return summary_of(np.array([o.correct for o in outs]), np.array([o.earliness for o in outs]),
                      np.array([o.frame is not None for o in outs]))


def summary_of(correct: np.ndarray, earliness: np.ndarray, decided: np.ndarray) -> dict:
    """``summary`` of per-sequence arrays (as ``Precomputed.arrays`` gives them)."""
    acc, e = float(correct.mean()), float(earliness.mean())
    return {"acc": acc, "earliness": e, "hm": hm(acc, e), "fraction_decided": float(decided.mean()),
            "n_sequences": int(len(correct))}


class Precomputed:
    """Labels and confidences of many sequences under one rule, computed once, so that trying many (k, threshold,
    min_frames) settings is cheap: ``DecisionStream.advance``'s streak for all sequences at once (valid frames
    packed left, padding never accepted)."""

    def __init__(self, rule: DecisionRule, preds: list) -> None:
        self.preds = list(preds)
        n = len(self.preds)
        valid = [np.flatnonzero(p.mask) for p in self.preds]
        self.n_valid = np.array([len(v) for v in valid], int)
        m = max([*self.n_valid, 1])
        self.labels = np.zeros((n, m), int)
        self.conf = np.full((n, m), -np.inf)
        self.frames = np.full((n, m), np.iinfo(np.int64).max // 2, dtype=np.int64)
        self.n_frames = np.array([p.n_frames for p in self.preds], float)
        self.right = np.zeros((n, max([len(p.class_names) for p in self.preds] + [1])), bool)  # label j right?
        for i, (p, v) in enumerate(zip(self.preds, valid)):
            labels, conf = rule.scores(p.probs)
            self.labels[i, :len(v)], self.conf[i, :len(v)], self.frames[i, :len(v)] = labels[v], conf[v], v
            if 0 <= p.target < len(p.class_names):
                self.right[i, :len(p.class_names)] = [c == p.class_names[p.target] for c in p.class_names]
        self._runs: dict[float, np.ndarray] = {}

    def subset(self, preds: list) -> "Precomputed":
        """The same precomputed rows for a subset of the sequences (e.g. one object's)."""
        index = {id(p): i for i, p in enumerate(self.preds)}
        rows = np.array([index[id(p)] for p in preds], int)
        sub = object.__new__(Precomputed)
        sub.preds = list(preds)
        for name in ("labels", "conf", "frames", "n_valid", "n_frames", "right"):
            setattr(sub, name, getattr(self, name)[rows])
        sub._runs = {}
        return sub

    def _run(self, threshold: float) -> np.ndarray:
        """Streak length after each packed valid frame (0 where the confidence is below ``threshold``)."""
        if threshold not in self._runs:
            ok = self.conf >= threshold
            cont = np.zeros_like(ok)
            cont[:, 1:] = ok[:, 1:] & ok[:, :-1] & (self.labels[:, 1:] == self.labels[:, :-1])
            j = np.broadcast_to(np.arange(ok.shape[1]), ok.shape)
            last_start = np.maximum.accumulate(np.where(ok & ~cont, j, -1), axis=1)
            self._runs[threshold] = np.where(ok, j - last_start + 1, 0).astype(np.int32)
        return self._runs[threshold]

    def decide(self, k: int, threshold: float, min_frames: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(decision frame, -1 if never; label, -1 if no valid frame) of every sequence."""
        cond = (self._run(float(threshold)) >= int(k)) & (self.frames + 1 >= int(min_frames))
        hit = cond.any(1)
        first = cond.argmax(1)
        rows = np.arange(len(self.preds))
        last = self.labels[rows, np.maximum(self.n_valid - 1, 0)]
        frame = np.where(hit, self.frames[rows, first], -1)
        label = np.where(hit, self.labels[rows, first], np.where(self.n_valid > 0, last, -1))
        return frame, label

    def arrays(self, rule: DecisionRule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(correct, earliness, decided) per sequence under ``rule``'s k, threshold and min_frames."""
        frame, label = self.decide(rule.k, rule.threshold, rule.min_frames)
        rows = np.arange(len(self.preds))
        correct = (label >= 0) & self.right[rows, np.maximum(label, 0)]
        return correct, np.where(frame >= 0, (frame + 1) / self.n_frames, 1.0), frame >= 0

    def outcomes(self, rule: DecisionRule) -> list[Outcome]:
        frame, label = self.decide(rule.k, rule.threshold, rule.min_frames)
        return [outcome(p, None if f < 0 else int(f), None if lab < 0 else int(lab))
                for p, f, lab in zip(self.preds, frame, label)]
