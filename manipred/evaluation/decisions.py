"""Early-decision metrics of ``metrics.json``: the decision at the tuned operating point, the accuracy–earliness
curve (on the test predictions, for display only: the operating point is the one tuned on training data), its
area, and the expected calibration error."""
from __future__ import annotations

import numpy as np

from manipred.decision import DecisionRule
from manipred.decision.outcomes import Outcome, Precomputed, outcomes, scorable, summary


def curve_auc(earliness: list[float], acc: list[float]) -> float | None:
    """Area under accuracy vs earliness on [0, 1] (trapezoids; the mean accuracy at equal earliness; the end
    points extended flat to 0 and 1)."""
    pts: dict[float, list[float]] = {}
    for e, a in zip(earliness, acc):
        if e is not None and a is not None:
            pts.setdefault(float(e), []).append(float(a))
    if not pts:
        return None
    from scipy.integrate import trapezoid

    xs = sorted(pts)
    ys = [float(np.mean(pts[x])) for x in xs]
    return float(trapezoid([ys[0], *ys, ys[-1]], [0.0, *xs, 1.0]))


def _curve_of(rule: DecisionRule, pre: Precomputed, values: list[float]) -> dict:
    rows = [summary(pre.outcomes(rule.with_params(**{rule.curve_param: v}))) for v in values]
    acc, ear = [r["acc"] for r in rows], [r["earliness"] for r in rows]
    return {"acc": acc, "earliness": ear, "hm": [r["hm"] for r in rows], "auc": curve_auc(ear, acc)}


def curve(rule: DecisionRule, preds: list, groups: dict[str, list]) -> dict:
    """The accuracy–earliness curve over ``rule.curve_values()``, all sequences and per object (``groups``:
    object -> predictions)."""
    values, pre = rule.curve_values(), Precomputed(rule, preds)
    return {"param": rule.curve_param, "values": values, **_curve_of(rule, pre, values),
            "tuned_value": getattr(rule, rule.curve_param),
            "per_object": {o: _curve_of(rule, pre.subset(g), values) for o, g in groups.items()}}


def decisions(preds: list, groups: dict[str, list], rule: DecisionRule) -> tuple[dict, dict[int, Outcome]]:
    """(the ``decision`` block, outcome per ``id(pred)``)."""
    outs = dict(zip(map(id, preds), outcomes(rule, preds)))
    block = {"rule": rule.spec(), "k": rule.k, "tau": rule.threshold, **summary([outs[id(p)] for p in preds]),
             "per_object": {o: summary([outs[id(p)] for p in g]) for o, g in groups.items()}}
    return block, outs


def ece(preds: list, temperature: float = 1.0, n_bins: int = 15) -> float | None:
    """torchmetrics' multiclass calibration error (L1) over the valid frames of labelled sequences, pooled."""
    import torch
    from torchmetrics.functional.classification import multiclass_calibration_error

    from manipred.decision import scale_temperature

    seqs = scorable(preds)
    if not seqs:
        return None
    P = np.concatenate([scale_temperature(p.probs[p.mask], temperature) for p in seqs])
    y = np.concatenate([np.full(int(p.mask.sum()), p.target) for p in seqs])
    if P.shape[1] < 2:
        return None
    return float(multiclass_calibration_error(torch.as_tensor(P), torch.as_tensor(y), num_classes=P.shape[1],
                                              n_bins=n_bins, norm="l1"))
