"""The one evaluator: every metric of ``metrics.json`` from a list of ``SequencePrediction``.

Metrics are computed on class *names* (a frame is correct when ``class_names[argmax(probs[t])]`` is the true
name), so a model that gives probability only to its object's actions is scored 5-way per object. A value that
cannot be computed is ``None``, never NaN, so the dict is plain JSON.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from manipred.core.contract import SequencePrediction
from manipred.core.errors import ConfigError, DataError
from manipred.decision.stable import StableRule
from manipred.evaluation.classification import (acc_at_touch, acc_frame, breakdown, confusion, curves, observed,
                                                video_correct)
from manipred.evaluation.decisions import curve, decisions, ece
from manipred.evaluation.forces import force_metrics
from manipred.evaluation.sequences import Seq, group_by, mean_of, plain


@dataclass(frozen=True)
class EvalConfig:
    """Knobs of the evaluator (``eval:`` in a config)."""

    curve_points_before: int = 20  # points frames [0, touch) are resampled to in acc_curve / entropy_curve
    curve_points_after: int = 40  # points frames [touch, T-1] (both ends included) are resampled to
    touch_offsets: tuple[int, ...] = (-10, 0, 10, 25)  # frames from the touching point for acc_at_touch
    stable_frames: int = 5  # the default stable rule's k (used where evaluate gets no rule)
    stable_prob: float = 0.5  # and its tau
    observed_points: int = 20  # P: auc_observed is over the fractions j / P, j = 1..P
    # time_to_reliable histogram: fixed edges (so folds can be averaged), values outside in the end bins
    ttr_hist_range: tuple[int, int] = (-50, 150)
    ttr_hist_bin: int = 10

    def __post_init__(self) -> None:
        for name in ("curve_points_before", "curve_points_after", "stable_frames", "observed_points",
                     "ttr_hist_bin"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"EvalConfig.{name} must be an integer >= 1, got {v!r}")
        if self.curve_points_after < 2:
            raise ConfigError(f"EvalConfig.curve_points_after must be >= 2, got {self.curve_points_after}")
        if not 0.0 <= float(self.stable_prob) <= 1.0:
            raise ConfigError(f"EvalConfig.stable_prob must be in [0, 1], got {self.stable_prob!r}")
        lo, hi = self.ttr_hist_range
        if not hi > lo:
            raise ConfigError(f"EvalConfig.ttr_hist_range must be (low, high) with high > low, got {(lo, hi)}")
        object.__setattr__(self, "touch_offsets", tuple(int(o) for o in self.touch_offsets))

    def rule(self, rule=None):
        """``rule``, else the stable rule of ``stable_frames`` / ``stable_prob``."""
        return rule if rule is not None else StableRule(self.stable_frames, self.stable_prob)


_TTR_QUANTILES = {"median": 0.5, "q10": 0.1, "q25": 0.25, "q75": 0.75, "q90": 0.9}


def _ttr(seqs: list[Seq], dec: dict[int, int | None], cfg: EvalConfig) -> dict:
    lo, hi = cfg.ttr_hist_range
    edges = np.arange(lo, hi + cfg.ttr_hist_bin, cfg.ttr_hist_bin)
    with_touch = [s for s in seqs if s.touch is not None]
    decided = [s for s in with_touch if dec[id(s)] is not None]
    rel = {id(s): dec[id(s)] - s.touch for s in decided}

    def stats(g: list[Seq]) -> dict:
        v = np.asarray([rel[id(s)] for s in g if id(s) in rel], dtype=np.float64)
        if not v.size:
            return {"n": 0, "mean": None, **dict.fromkeys(_TTR_QUANTILES), "min": None, "max": None}
        qs = np.quantile(v, list(_TTR_QUANTILES.values()))
        return {"n": int(v.size), "mean": float(v.mean()), **dict(zip(_TTR_QUANTILES, qs.tolist())),
                "min": float(v.min()), "max": float(v.max())}

    v = np.clip(np.asarray(list(rel.values()), dtype=np.float64), edges[0], edges[-1] - 1e-9)
    counts, _ = np.histogram(v, bins=edges)
    return {"unit": "frames", **stats(decided), "n_never_decided": len(with_touch) - len(decided),
            "n_excluded_no_touch": len(seqs) - len(with_touch),
            "n_correct": int(sum(bool(s.correct[dec[id(s)]]) for s in decided)),
            "per_object": {o: {**stats(g), "n_never_decided": sum(dec[id(s)] is None for s in g)}
                           for o, g in group_by(with_touch, "obj").items()},
            "histogram": {"edges": edges.tolist(), "counts": counts.astype(int).tolist()}}


def evaluate(preds: list[SequencePrediction], cfg: EvalConfig = EvalConfig(), rule=None) -> dict:
    """All metrics of one run (one fold) as a plain-JSON dict; each key is defined in docs/EVALUATION.md.

    Only frames with ``mask`` True count. A sequence with ``target < 0`` (unknown label) is left out of every
    classification metric but counts for the force metrics; one with no valid frame is left out of everything
    (``n_sequences_empty``). A sequence's object is its true class name before ``/`` (else ``meta["object"]``).
    ``rule`` is the decision rule tuned on the training fold (default ``cfg.rule()``).
    """
    if not preds:
        raise DataError("evaluate: no predictions given")
    seqs_all = [Seq(p) for p in preds]
    seqs_nonempty = [s for s in seqs_all if s.n_valid > 0]
    seqs = [s for s in seqs_nonempty if s.labelled]

    out: dict[str, Any] = {"n_sequences": len(seqs_all), "n_sequences_labelled": len(seqs),
                           "n_sequences_empty": len(seqs_all) - len(seqs_nonempty),
                           "n_frames": int(sum(s.n_valid for s in seqs_all)),
                           "n_sequences_touch_known": sum(s.touch is not None for s in seqs_all)}
    if seqs:
        vid_ok = {id(s): video_correct(s) for s in seqs}
        out["acc_frame"], out["acc_frame_pooled"] = acc_frame(seqs)
        out["acc_video"] = mean_of(float(v) for v in vid_ok.values())
        per_action = {a: breakdown(g, vid_ok) for a, g in group_by(seqs, "cls").items()}
        out["acc_video_macro"] = mean_of(v["acc_video"] for v in per_action.values())
        out["chance"] = mean_of(1.0 / len(s.obj_classes) for s in seqs)
        out["chance_all_classes"] = mean_of(1.0 / len(s.p.class_names) for s in seqs)
        out["per_object"], out["per_action"] = {}, per_action
        for o, g in group_by(seqs, "obj").items():
            macro = mean_of(per_action[a]["acc_video"] for a in dict.fromkeys(x.true_name for x in g))
            out["per_object"][o] = {**breakdown(g, vid_ok), "acc_video_macro": macro,
                                    "chance": mean_of(1.0 / len(s.obj_classes) for s in g)}
        out["acc_curve"], out["entropy_curve"] = curves(seqs, cfg.curve_points_before, cfg.curve_points_after)
        out["acc_at_touch"] = acc_at_touch(seqs, cfg.touch_offsets)
        out["confusion"] = confusion(seqs)
        out["acc_observed_curve"], auc = observed(seqs, cfg.observed_points)
        out["auc_observed"], out["auc_observed_per_object"] = auc["all"], auc["per_object"]
        rule, preds = cfg.rule(rule), [s.p for s in seqs]
        groups = {o: [s.p for s in g] for o, g in group_by(seqs, "obj").items()}
        decision, outs = decisions(preds, groups, rule)
        out["earliness"], out["hm"], out["decision"] = decision["earliness"], decision["hm"], decision
        out["decision_curve"], out["ece"] = curve(rule, preds, groups), ece(preds)
        if rule.temperature != 1.0:
            out["ece_calibrated"] = ece(preds, rule.temperature)
        out["time_to_reliable"] = _ttr(seqs, {id(s): outs[id(s.p)].frame for s in seqs}, cfg)
    else:
        out.update(dict.fromkeys(("acc_frame", "acc_frame_pooled", "acc_video", "acc_video_macro", "chance",
                                  "chance_all_classes", "auc_observed", "earliness", "hm", "ece")))
        out.update({k: {} for k in ("per_object", "per_action", "acc_curve", "entropy_curve", "acc_at_touch",
                                    "confusion", "acc_observed_curve", "auc_observed_per_object", "decision",
                                    "time_to_reliable", "decision_curve")})
    out.update(force_metrics(seqs_nonempty))
    out["config"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
    return plain(out)
