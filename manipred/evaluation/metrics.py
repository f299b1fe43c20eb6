"""The one evaluator: every metric of ``metrics.json`` from a list of ``SequencePrediction``.

Conventions shared by every metric (the README pastes the per-key definitions from ``evaluate``'s docstring):

* Everything is computed on class *names*, not indices: a frame is correct when
  ``class_names[argmax(probs[t])] == class_names[target]``. The argmax is over all classes, so a model that
  puts zero probability outside the object's five actions is automatically scored 5-way per object.
* Only frames with ``mask`` True count. A sequence with ``target < 0`` (unknown label) is left out of every
  classification metric but still counts for force metrics; a sequence with no valid frame is left out of
  everything (``n_sequences_empty``).
* The object of a sequence is the part of its true class name before ``/`` (falling back to
  ``meta["object"]``); its *object classes* are the class names sharing that prefix.
* A value that cannot be computed (no sequence qualifies) is ``None`` in the returned dict (never NaN), so the
  dict is plain JSON.

Where the parts live: ``scores`` (decision frame, video scores, entropy, the touch-aligned axis), ``sequences``
(what is derived once per sequence, grouping, plain JSON), ``classification`` and ``forces`` (the metric
blocks), ``folds`` (``aggregate`` over folds); this module has ``EvalConfig``, the decision blocks and
``evaluate``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from manipred.core.contract import SequencePrediction
from manipred.core.errors import ConfigError, DataError
from manipred.evaluation.classification import (acc_at_touch, acc_frame, breakdown, confusion, curves, observed,
                                                video_correct)
from manipred.evaluation.forces import force_metrics
from manipred.evaluation.sequences import Seq, group_by, mean_of, plain


@dataclass(frozen=True)
class EvalConfig:
    """Knobs of the evaluator.

    curve_points_before: points the part *before* the touching point (frames ``[0, touch)``) is resampled to
        in ``acc_curve`` / ``entropy_curve``.
    curve_points_after: points the part *from* the touching point to the last frame (``[touch, T-1]``,
        both ends included) is resampled to.
    touch_offsets: frame offsets from the touching point for ``acc_at_touch`` (the paper's -10, 0, +10, +25).
    stable_frames: stability rule k -- the label must stay the same for k consecutive valid frames ...
    stable_prob: stability rule tau -- ... each with top probability >= tau.
    observed_points: number of equally spaced observed fractions ``j / P, j = 1..P`` for ``auc_observed``.
    ttr_hist_range: (low, high) frames relative to the touching point covered by the ``time_to_reliable``
        histogram; values outside are counted in the first / last bin (fixed edges so folds can be averaged).
    ttr_hist_bin: histogram bin width in frames.
    """

    curve_points_before: int = 20
    curve_points_after: int = 40
    touch_offsets: tuple[int, ...] = (-10, 0, 10, 25)
    stable_frames: int = 5
    stable_prob: float = 0.5
    observed_points: int = 20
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


# ---------------------------------------------------------------------------------------------- decisions

def _decisions(seqs: list[Seq], cfg: EvalConfig, rule=None) -> tuple[dict, dict[int, int | None]]:
    """The decision block (``manipred.evaluation.decisions``) for ``rule`` (default: ``stable`` with the
    EvalConfig's k / tau); returns it and the decision frame per sequence."""
    from manipred.decision.stable import StableRule
    from manipred.evaluation.decisions import decisions

    rule = rule if rule is not None else StableRule(cfg.stable_frames, cfg.stable_prob)
    groups = {o: [s.p for s in g] for o, g in group_by(seqs, "obj").items()}
    block, outs = decisions([s.p for s in seqs], groups, rule)
    return block, {id(s): outs[id(s.p)].frame for s in seqs}


def _decision_extras(seqs: list[Seq], decision: dict, rule) -> dict:
    from manipred.decision import build
    from manipred.evaluation.decisions import curve, ece

    rule = rule if rule is not None else build(decision["rule"])
    preds = [s.p for s in seqs]
    out = {"decision_curve": curve(rule, preds, {o: [s.p for s in g] for o, g in group_by(seqs, "obj").items()}),
           "ece": ece(preds)}
    if rule.temperature != 1.0:
        out["ece_calibrated"] = ece(preds, rule.temperature)
    return out


def _ttr(seqs: list[Seq], dec: dict[int, int | None], cfg: EvalConfig) -> dict:
    lo, hi = cfg.ttr_hist_range
    edges = np.arange(lo, hi + cfg.ttr_hist_bin, cfg.ttr_hist_bin)
    with_touch = [s for s in seqs if s.touch is not None]
    decided = [s for s in with_touch if dec[id(s)] is not None]
    rel = {id(s): dec[id(s)] - s.touch for s in decided}

    def stats(g: list[Seq]) -> dict:
        v = np.asarray([rel[id(s)] for s in g if id(s) in rel], dtype=np.float64)
        if not v.size:
            return {"n": 0, "mean": None, "median": None, "q10": None, "q25": None, "q75": None, "q90": None,
                    "min": None, "max": None}
        qs = np.quantile(v, [0.1, 0.25, 0.5, 0.75, 0.9])
        return {"n": int(v.size), "mean": float(v.mean()), "median": float(qs[2]), "q10": float(qs[0]),
                "q25": float(qs[1]), "q75": float(qs[3]), "q90": float(qs[4]), "min": float(v.min()),
                "max": float(v.max())}

    v = np.clip(np.asarray(list(rel.values()), dtype=np.float64), edges[0], edges[-1] - 1e-9)
    counts, _ = np.histogram(v, bins=edges)
    return {"unit": "frames", **stats(decided), "n_never_decided": len(with_touch) - len(decided),
            "n_excluded_no_touch": len(seqs) - len(with_touch),
            "n_correct": int(sum(bool(s.correct[dec[id(s)]]) for s in decided)),
            "per_object": {o: {**stats(g), "n_never_decided": sum(dec[id(s)] is None for s in g)}
                           for o, g in group_by(with_touch, "obj").items()},
            "histogram": {"edges": edges.tolist(), "counts": counts.astype(int).tolist()}}


# ---------------------------------------------------------------------------------------------- entry point

def evaluate(preds: list[SequencePrediction], cfg: EvalConfig = EvalConfig(), rule=None) -> dict:
    """All metrics of one run (one fold) as a plain-JSON dict. Definitions, key by key:

    ``acc_frame``: per-frame accuracy, averaged per sequence (mean over valid frames of each labelled
    sequence, then mean over sequences, so long videos do not dominate); ``acc_frame_pooled`` pools all
    valid frames instead. ``acc_video``: fraction of labelled sequences whose whole-video class
    (argmax of ``video_scores``: linearly weighted average, weight t+1 at frame t) is right;
    ``acc_video_macro``: mean over true classes of the per-class ``acc_video`` -- the paper's "Avg." row.
    ``per_object`` / ``per_action``: the same (acc_frame, acc_frame_pooled, acc_video, n_sequences,
    n_frames) per object and per true class "object/action"; per_object also has ``acc_video_macro``
    (mean of its classes, the paper's per-object figure) and ``chance``. ``chance``: mean over sequences of
    1 / (number of classes of the sequence's object) -- 0.2 for five actions per object;
    ``chance_all_classes`` = 1 / C.

    ``acc_curve`` / ``entropy_curve``: sequences aligned at the touching point, frames ``[0, touch)``
    resampled (nearest frame) to ``curve_points_before`` points at x in [-1, 0) and ``[touch, T-1]`` to
    ``curve_points_after`` points at x in [0, 1]; ``touch_index`` is the index of x = 0 (the touch frame).
    Each point is the mean over sequences (``count`` = sequences contributing; masked frames and the empty
    before-part of a sequence touching at frame 0 contribute nothing). Sequences without a touch frame
    (``touch_frame`` < 0 or >= T) are left out (``n_excluded_no_touch``). Entropy is in nats over all C
    classes (``0 log 0 = 0``); ``*_norm`` divides it by log of the number of the object's classes
    (1 = uniform over the object's actions). Both have ``per_object`` and ``per_action`` curves.

    ``acc_at_touch``: accuracy of the per-frame prediction at frame touch + offset; an offset before the
    first or past the last frame is clamped to it (``n_clamped``), a masked frame is left out
    (``n_masked``), sequences without touch frame are left out; ``n`` = sequences per offset.

    ``confusion``: per object, a K x K matrix (rows true, columns predicted, over the object's classes)
    of the video-level predictions via torchmetrics; a video predicted as another object's class is
    counted in ``other`` (per true class); ``normalized`` divides each row by its total incl. ``other``.

    ``auc_observed``: mean accuracy of the per-frame prediction at the last observed frame
    ``ceil(q T) - 1`` for q = j / P, j = 1..P -- the area under accuracy vs fraction observed (step rule);
    the curve is in ``acc_observed_curve``, per object in ``auc_observed_per_object``.

    ``earliness`` / ``hm`` / ``decision``: the decision rule ``rule`` (a ``manipred.decision`` rule, as tuned
    on the training fold; default the ``stable`` rule with k = stable_frames, tau = stable_prob) gives a
    decision frame d; the decision is the label at d and earliness (d + 1) / T. A sequence never decided
    counts with the label of its last valid frame and earliness 1.0. ``decision.acc`` is the mean decision
    accuracy, ``earliness`` the mean earliness, ``hm`` the harmonic mean of decision accuracy and
    1 - earliness (0 if both are 0) -- the tuned operating point; ``decision.rule`` the rule's name and
    parameters, ``decision.per_object`` the same per object. ``decision_curve``: accuracy, earliness and hm
    for every value of the rule's ``param`` in ``values`` (the other parameters as tuned), on these (test)
    predictions, for display only; ``auc`` the area under accuracy vs earliness on [0, 1]; per object too.
    ``ece``: expected calibration error of the per-frame probabilities (torchmetrics, 15 bins, L1, pooled
    over valid frames); ``ece_calibrated`` the same after the rule's temperature (only when it is not 1).

    ``time_to_reliable``: d - touch_frame in frames over sequences that were decided and have a touch frame:
    mean, median, quantiles, min/max, ``n``, ``n_never_decided``, ``n_correct``, per object, and a
    histogram with fixed edges (``ttr_hist_range`` / ``ttr_hist_bin``, outliers in the end bins).

    Forces (only when some sequence has both ``forces`` and ``forces_true``; otherwise the keys are absent):
    errors over valid frames, pooled over frames and sequences: ``force_mae``, ``force_rmse``, ``force_r``
    (Pearson over all frames and fingers), ``force_mae_per_finger`` / ``force_rmse_per_finger`` /
    ``force_r_per_finger`` (finger -> value, fingers ``FINGERS``), ``force_mae_per_action``
    ("object/action" -> MAE), ``force_n_sequences``, ``force_n_frames``.

    Counts: ``n_sequences`` (all given), ``n_sequences_labelled`` (used for classification metrics),
    ``n_sequences_empty`` (no valid frame), ``n_frames`` (valid frames of all sequences),
    ``n_sequences_touch_known`` (sequences with a touch frame in ``[0, T)``: only these enter the
    touch-aligned metrics ``acc_curve``, ``entropy_curve``, ``acc_at_touch`` and ``time_to_reliable``; the
    metrics over fraction observed -- ``acc_observed_curve``, AUC, earliness, HM -- cover all).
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
        per_object = {}
        for o, g in group_by(seqs, "obj").items():
            b = breakdown(g, vid_ok)
            b["acc_video_macro"] = mean_of(per_action[a]["acc_video"] for a in dict.fromkeys(x.true_name for x in g))
            b["chance"] = mean_of(1.0 / len(s.obj_classes) for s in g)
            per_object[o] = b
        out["per_object"], out["per_action"] = per_object, per_action
        out["acc_curve"], out["entropy_curve"] = curves(seqs, cfg.curve_points_before, cfg.curve_points_after)
        out["acc_at_touch"] = acc_at_touch(seqs, cfg.touch_offsets)
        out["confusion"] = confusion(seqs)
        out["acc_observed_curve"], auc = observed(seqs, cfg.observed_points)
        out["auc_observed"], out["auc_observed_per_object"] = auc["all"], auc["per_object"]
        decision, dec = _decisions(seqs, cfg, rule)
        out["earliness"], out["hm"], out["decision"] = decision["earliness"], decision["hm"], decision
        out.update(_decision_extras(seqs, decision, rule))
        out["time_to_reliable"] = _ttr(seqs, dec, cfg)
    else:
        for k in ("acc_frame", "acc_frame_pooled", "acc_video", "acc_video_macro", "chance",
                  "chance_all_classes", "auc_observed", "earliness", "hm", "ece"):
            out[k] = None
        for k in ("per_object", "per_action", "acc_curve", "entropy_curve", "acc_at_touch", "confusion",
                  "acc_observed_curve", "auc_observed_per_object", "decision", "time_to_reliable",
                  "decision_curve"):
            out[k] = {}
    out.update(force_metrics(seqs_nonempty))
    out["config"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
    return plain(out)
