"""Decision outcomes of a rule over many sequences: accuracy, earliness and their harmonic mean.

Definitions (shared by the tuner and the evaluator): the decision of a sequence is ``rule.decide(probs,
mask)``; it is right when ``class_names[label] == class_names[target]``; earliness is ``(frame + 1) / T``
(T = the sequence's frame count), and 1.0 for a sequence never committed (which is then scored with the label
of its last valid frame). ``hm`` is the harmonic mean of accuracy and 1 − earliness (0 when both are 0).
Only labelled sequences with at least one valid frame count.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipred.decision.base import DecisionRule, DecisionStream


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
    return [outcome(p, *_decide(rule, p)) for p in preds]


def _decide(rule: DecisionRule, p) -> tuple[int | None, int | None]:
    d = rule.decide(p.probs, p.mask)
    return d.frame, d.label


def hm(acc: float | None, earliness: float | None) -> float | None:
    if acc is None or earliness is None:
        return None
    b = 1.0 - earliness
    return 0.0 if acc + b == 0 else 2 * acc * b / (acc + b)


def summary(outs: list[Outcome]) -> dict:
    if not outs:
        return {"acc": None, "earliness": None, "hm": None, "fraction_decided": None, "n_sequences": 0}
    acc = float(np.mean([o.correct for o in outs]))
    e = float(np.mean([o.earliness for o in outs]))
    return {"acc": acc, "earliness": e, "hm": hm(acc, e),
            "fraction_decided": float(np.mean([o.frame is not None for o in outs])), "n_sequences": len(outs)}


class Precomputed:
    """Labels and confidences of many sequences under one rule's confidence, computed once, so that trying
    many (k, threshold) settings only re-runs the streak (``DecisionStream.advance``, the same code as
    ``decide`` and streaming)."""

    def __init__(self, rule: DecisionRule, preds: list) -> None:
        self.preds = preds
        self.rows = []
        for p in preds:
            labels, conf = rule.scores(p.probs)
            self.rows.append((labels.tolist(), conf.tolist(), p.mask.tolist()))

    def subset(self, preds: list) -> "Precomputed":
        """The same precomputed rows for a subset of the sequences (e.g. one object's)."""
        index = {id(p): i for i, p in enumerate(self.preds)}
        sub = object.__new__(Precomputed)
        sub.preds, sub.rows = list(preds), [self.rows[index[id(p)]] for p in preds]
        return sub

    def outcomes(self, rule: DecisionRule) -> list[Outcome]:
        out = []
        for p, (labels, conf, valid) in zip(self.preds, self.rows):
            s = DecisionStream(rule)
            for lab, c, v in zip(labels, conf, valid):
                if s.advance(lab, c, v):
                    break
            d = s.result()
            out.append(outcome(p, d.frame, d.label))
        return out
