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
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Iterable

import numpy as np

from manipred.contract import FINGERS, SequencePrediction
from manipred.errors import ConfigError, DataError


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


# ----------------------------------------------------------------------------------------------- building blocks

def decision_frame(probs: np.ndarray, k: int, tau: float, mask: np.ndarray | None = None) -> int | None:
    """The ``stable`` decision rule's frame (``manipred.decision.stable``, the one implementation, shared with
    the streaming predictor): the first frame ``t`` at which the argmax label has been the same over the last
    ``k`` valid frames (``t`` included) with top probability ``>= tau`` at each; ``None`` if that never happens.
    Masked frames neither extend nor break a streak; only past frames are used (causal)."""
    from manipred.decision.stable import StableRule

    if k < 1:
        raise ConfigError(f"decision_frame: k must be >= 1, got {k}")
    return StableRule(k, tau).decide(probs, mask).frame


def video_scores(probs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Whole-video class scores: linearly weighted average of the valid frames' scores.

    Frame ``t`` (0-based, of T) gets weight ``t + 1`` -- largest at the last frame, 1 at the first --
    and masked frames weight 0; weights are normalised to sum to 1, so the result is a distribution when
    the rows are. Raises ``DataError`` if no frame is valid.
    """
    probs = np.asarray(probs, dtype=np.float64)
    T = probs.shape[0]
    valid = np.ones(T, bool) if mask is None else np.asarray(mask, bool)
    w = np.arange(1, T + 1, dtype=np.float64) * valid
    if w.sum() <= 0:
        raise DataError("video_scores: no valid frame")
    return (w[:, None] * probs).sum(0) / w.sum()


def entropy(probs: np.ndarray) -> np.ndarray:
    """Per-row Shannon entropy in nats, with ``0 log 0 = 0`` (exact zeros from baselines are fine)."""
    p = np.clip(np.asarray(probs, dtype=np.float64), 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return terms.sum(-1)


def aligned_indices(n_frames: int, touch: int, n_before: int, n_after: int) -> np.ndarray:
    """Frame index sampled at each point of the touch-aligned time axis (nearest-frame resampling).

    Before part: ``floor(i * touch / n_before)``, ``i = 0..n_before-1`` (frame 0 .. just before contact;
    ``-1`` = no frame when ``touch == 0``). After part: ``touch + floor(j * (T-1-touch) / (n_after-1) + 1/2)``,
    ``j = 0..n_after-1``, so point ``n_before`` is exactly the touch frame and the last point the last frame.
    """
    if touch > 0:
        before = np.floor(np.arange(n_before) * touch / n_before).astype(int)
    else:
        before = np.full(n_before, -1, int)
    after = touch + np.floor(np.arange(n_after) * (n_frames - 1 - touch) / (n_after - 1) + 0.5).astype(int)
    return np.concatenate([before, after])


def aligned_axis(n_before: int, n_after: int) -> np.ndarray:
    """x of the aligned axis: ``-1 + i/n_before`` before contact (in ``[-1, 0)``), ``j/(n_after-1)`` after
    (``[0, 1]``); the touching point is x = 0 at index ``n_before``."""
    return np.concatenate([-1.0 + np.arange(n_before) / n_before, np.arange(n_after) / (n_after - 1)])


# -------------------------------------------------------------------------------------------------- helpers

def _obj_of(name: str) -> str:
    return name.split("/", 1)[0] if "/" in name else ""


class _Seq:
    """Per-sequence quantities derived once."""

    def __init__(self, p: SequencePrediction) -> None:
        self.p = p
        self.T = p.n_frames
        self.valid = p.mask
        self.n_valid = int(self.valid.sum())
        names = list(p.class_names)
        self.labelled = 0 <= p.target < len(names)
        meta = p.meta or {}
        if self.labelled:
            self.true_name = names[p.target]
        elif meta.get("object") is not None and meta.get("action") is not None:
            self.true_name = f"{meta['object']}/{meta['action']}"
        else:
            self.true_name = "unknown"
        self.obj = _obj_of(self.true_name) or str(meta.get("object", "all"))
        prefix = self.true_name.split("/", 1)[0] + "/" if "/" in self.true_name else None
        self.obj_classes = [c for c in names if prefix and c.startswith(prefix)] or names
        self.pred_names = np.asarray(names, dtype=object)[p.probs.argmax(1)]
        self.correct = self.pred_names == self.true_name  # T bools (meaningful only if labelled)
        self.ent = entropy(p.probs)
        self.log_k = math.log(len(self.obj_classes)) if len(self.obj_classes) > 1 else 1.0
        t = int(p.touch_frame)
        self.touch = t if 0 <= t < self.T else None


def _mean(x: Iterable[float]) -> float | None:
    a = np.asarray(list(x), dtype=np.float64)
    a = a[~np.isnan(a)]
    return float(a.mean()) if a.size else None


def _nanmean_rows(rows: list[np.ndarray]) -> tuple[list, list]:
    """Point-wise mean over rows, ignoring NaN; returns (means with None, counts)."""
    if not rows:
        return [], []
    a = np.vstack(rows)
    cnt = (~np.isnan(a)).sum(0)
    with np.errstate(invalid="ignore"):
        m = np.where(cnt > 0, np.nansum(a, 0) / np.maximum(cnt, 1), np.nan)
    return _clean(m.tolist()), cnt.astype(int).tolist()


def _clean(o: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (plain JSON)."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def _groups(seqs: list[_Seq], key: str) -> dict[str, list[_Seq]]:
    """Group by object or by true class name, in order of first appearance in the class lists."""
    order: list[str] = []
    for s in seqs:
        for c in s.p.class_names:
            k = _obj_of(c) or "all" if key == "obj" else c
            if k not in order:
                order.append(k)
    out: dict[str, list[_Seq]] = {}
    for s in seqs:
        k = s.obj if key == "obj" else s.true_name
        out.setdefault(k, []).append(s)
    ordered = {k: out[k] for k in order if k in out}
    ordered.update({k: v for k, v in out.items() if k not in ordered})
    return ordered


def _pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return None
    import torch
    from torchmetrics.functional import pearson_corrcoef

    return float(pearson_corrcoef(torch.as_tensor(a), torch.as_tensor(b)))


# -------------------------------------------------------------------------------------------------- metrics

def _acc_frame(seqs: list[_Seq]) -> tuple[float | None, float | None]:
    """(per-sequence averaged, pooled) frame accuracy."""
    per_seq = [float(s.correct[s.valid].mean()) for s in seqs]
    n = sum(s.n_valid for s in seqs)
    pooled = sum(int(s.correct[s.valid].sum()) for s in seqs) / n if n else None
    return _mean(per_seq), pooled


def _video_correct(s: _Seq) -> bool:
    scores = video_scores(s.p.probs, s.valid)
    return s.p.class_names[int(np.argmax(scores))] == s.true_name


def _video_pred(s: _Seq) -> str:
    return s.p.class_names[int(np.argmax(video_scores(s.p.probs, s.valid)))]


def _breakdown(seqs: list[_Seq], vid_ok: dict[int, bool]) -> dict:
    af, afp = _acc_frame(seqs)
    return {"acc_frame": af, "acc_frame_pooled": afp,
            "acc_video": _mean(float(vid_ok[id(s)]) for s in seqs),
            "n_sequences": len(seqs), "n_frames": sum(s.n_valid for s in seqs)}


def _curves(seqs: list[_Seq], cfg: EvalConfig) -> tuple[dict, dict]:
    nb, na = cfg.curve_points_before, cfg.curve_points_after
    x = aligned_axis(nb, na)
    rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for s in seqs:
        if s.touch is None:
            continue
        idx = aligned_indices(s.T, s.touch, nb, na)
        ok = idx >= 0
        safe = np.where(ok, idx, 0)
        ok &= s.valid[safe]
        acc = np.where(ok, s.correct[safe].astype(float), np.nan)
        ent = np.where(ok, s.ent[safe], np.nan)
        rows[id(s)] = (acc, ent, ent / s.log_k)
    used = [s for s in seqs if id(s) in rows]

    def block(i: int) -> tuple[list, list, dict, dict]:
        mean, cnt = _nanmean_rows([rows[id(s)][i] for s in used])
        po = {o: _nanmean_rows([rows[id(s)][i] for s in g])[0] for o, g in _groups(used, "obj").items()}
        pa = {a: _nanmean_rows([rows[id(s)][i] for s in g])[0] for a, g in _groups(used, "cls").items()}
        return mean, cnt, po, pa

    head = {"x": x.tolist(), "touch_index": nb, "points_before": nb, "points_after": na,
            "n_sequences": len(used), "n_excluded_no_touch": len(seqs) - len(used)}
    m, c, po, pa = block(0)
    acc = {**head, "mean": m, "count": c, "per_object": po, "per_action": pa}
    m, c, po, pa = block(1)
    mn, _, pon, pan = block(2)
    ent = {**head, "unit": "nats", "mean": m, "count": c, "per_object": po, "per_action": pa,
           "mean_norm": mn, "per_object_norm": pon, "per_action_norm": pan}
    return acc, ent


def _acc_at_touch(seqs: list[_Seq], cfg: EvalConfig) -> dict:
    keys = [str(o) for o in cfg.touch_offsets]
    vals: dict[int, dict[str, float]] = {}
    n_clamped = {k: 0 for k in keys}
    n_masked = {k: 0 for k in keys}
    for s in seqs:
        if s.touch is None:
            continue
        v = {}
        for o, k in zip(cfg.touch_offsets, keys):
            f = s.touch + o
            if f < 0 or f >= s.T:
                n_clamped[k] += 1
                f = min(max(f, 0), s.T - 1)
            if s.valid[f]:
                v[k] = float(s.correct[f])
            else:
                n_masked[k] += 1
                v[k] = np.nan
        vals[id(s)] = v
    used = [s for s in seqs if id(s) in vals]

    def summary(g: list[_Seq]) -> dict:
        return {k: _mean(vals[id(s)][k] for s in g) for k in keys}

    def counts(g: list[_Seq]) -> dict:
        return {k: int(sum(not np.isnan(vals[id(s)][k]) for s in g)) for k in keys}

    return {"offsets": list(cfg.touch_offsets), "all": summary(used), "n": counts(used),
            "n_clamped": n_clamped, "n_masked": n_masked, "n_excluded_no_touch": len(seqs) - len(used),
            "per_object": {o: summary(g) for o, g in _groups(used, "obj").items()},
            "per_object_n": {o: counts(g) for o, g in _groups(used, "obj").items()},
            "per_action": {a: summary(g) for a, g in _groups(used, "cls").items()}}


def _observed(seqs: list[_Seq], cfg: EvalConfig) -> tuple[dict, dict]:
    P = cfg.observed_points
    q = np.arange(1, P + 1) / P
    rows = {}
    for s in seqs:
        f = np.clip(np.ceil(q * s.T).astype(int) - 1, 0, s.T - 1)
        rows[id(s)] = np.where(s.valid[f], s.correct[f].astype(float), np.nan)
    mean, cnt = _nanmean_rows([rows[id(s)] for s in seqs])
    po = {o: _nanmean_rows([rows[id(s)] for s in g])[0] for o, g in _groups(seqs, "obj").items()}

    def auc(curve: list) -> float | None:
        return _mean(np.nan if v is None else v for v in curve)

    curve = {"x": q.tolist(), "mean": mean, "count": cnt, "per_object": po}
    return curve, {"all": auc(mean), "per_object": {o: auc(c) for o, c in po.items()}}


def _decisions(seqs: list[_Seq], cfg: EvalConfig, rule=None) -> tuple[dict, dict[int, int | None]]:
    """The decision block (``manipred.evaluation.decisions``) for ``rule`` (default: ``stable`` with the
    EvalConfig's k / tau); returns it and the decision frame per sequence."""
    from manipred.decision.stable import StableRule
    from manipred.evaluation.decisions import decisions

    rule = rule if rule is not None else StableRule(cfg.stable_frames, cfg.stable_prob)
    groups = {o: [s.p for s in g] for o, g in _groups(seqs, "obj").items()}
    block, outs = decisions([s.p for s in seqs], groups, rule)
    return block, {id(s): outs[id(s.p)].frame for s in seqs}


def _decision_extras(seqs: list[_Seq], decision: dict, rule) -> dict:
    from manipred.decision import build
    from manipred.evaluation.decisions import curve, ece

    rule = rule if rule is not None else build(decision["rule"])
    preds = [s.p for s in seqs]
    out = {"decision_curve": curve(rule, preds, {o: [s.p for s in g] for o, g in _groups(seqs, "obj").items()}),
           "ece": ece(preds)}
    if rule.temperature != 1.0:
        out["ece_calibrated"] = ece(preds, rule.temperature)
    return out


def _ttr(seqs: list[_Seq], dec: dict[int, int | None], cfg: EvalConfig) -> dict:
    lo, hi = cfg.ttr_hist_range
    edges = np.arange(lo, hi + cfg.ttr_hist_bin, cfg.ttr_hist_bin)
    with_touch = [s for s in seqs if s.touch is not None]
    decided = [s for s in with_touch if dec[id(s)] is not None]
    rel = {id(s): dec[id(s)] - s.touch for s in decided}

    def stats(g: list[_Seq]) -> dict:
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
                           for o, g in _groups(with_touch, "obj").items()},
            "histogram": {"edges": edges.tolist(), "counts": counts.astype(int).tolist()}}


def _confusion(seqs: list[_Seq]) -> dict:
    import torch
    from torchmetrics.functional.classification import multiclass_confusion_matrix

    out = {}
    for o, g in _groups(seqs, "obj").items():
        classes: list[str] = []
        for s in g:
            classes += [c for c in s.obj_classes if c not in classes]
        index = {c: i for i, c in enumerate(classes)}
        K = len(classes)
        tgt, prd, other = [], [], np.zeros(K, int)
        for s in g:
            t, p = index[s.true_name], _video_pred(s)
            if p in index:
                tgt.append(t)
                prd.append(index[p])
            else:
                other[t] += 1
        if tgt and K > 1:
            cm = multiclass_confusion_matrix(torch.tensor(prd), torch.tensor(tgt), num_classes=K).numpy()
        else:
            cm = np.zeros((K, K), int)
            for t, p in zip(tgt, prd):
                cm[t, p] += 1
        rows = cm.sum(1) + other
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = np.where(rows[:, None] > 0, cm / np.maximum(rows[:, None], 1), np.nan)
        out[o] = {"classes": classes, "matrix": cm.astype(int).tolist(), "other": other.tolist(),
                  "normalized": _clean(norm)}
    return out


def _forces(preds: list[_Seq]) -> dict:
    import torch
    from torchmetrics.functional import mean_absolute_error, mean_squared_error

    fs = [s for s in preds if s.p.forces is not None and s.p.forces_true is not None and s.n_valid]
    if not fs:
        return {}
    M = fs[0].p.forces.shape[1]
    for s in fs:
        if s.p.forces.shape[1] != M or s.p.forces_true.shape[1] != M:
            raise DataError(f"{s.p.seq_id}: forces must all have {M} columns like the first sequence")
    names = list(FINGERS) if M == len(FINGERS) else [f"f{i}" for i in range(M)]
    P = np.vstack([s.p.forces[s.valid] for s in fs])
    Y = np.vstack([s.p.forces_true[s.valid] for s in fs])
    ok = ~(np.isnan(P) | np.isnan(Y))
    pt, yt = torch.as_tensor(P[ok.all(1)]), torch.as_tensor(Y[ok.all(1)])

    def mae(a: np.ndarray, b: np.ndarray) -> float | None:
        m = ~(np.isnan(a) | np.isnan(b))
        if not m.any():
            return None
        return float(mean_absolute_error(torch.as_tensor(a[m]), torch.as_tensor(b[m])))

    per_action: dict[str, float | None] = {}
    for a, g in _groups(fs, "cls").items():
        per_action[a] = mae(np.vstack([s.p.forces[s.valid] for s in g]),
                            np.vstack([s.p.forces_true[s.valid] for s in g]))
    return {
        "force_mae": float(mean_absolute_error(pt, yt)) if pt.numel() else None,
        "force_rmse": float(mean_squared_error(pt, yt, squared=False)) if pt.numel() else None,
        "force_r": _pearson(pt.numpy().ravel(), yt.numpy().ravel()),
        "force_mae_per_finger": {n: mae(P[:, i], Y[:, i]) for i, n in enumerate(names)},
        "force_rmse_per_finger": {n: (None if not ok[:, i].any() else
                                      float(np.sqrt(np.mean((P[ok[:, i], i] - Y[ok[:, i], i]) ** 2))))
                                  for i, n in enumerate(names)},
        "force_r_per_finger": {n: _pearson(P[ok[:, i], i], Y[ok[:, i], i]) for i, n in enumerate(names)},
        "force_mae_per_action": per_action,
        "force_n_sequences": len(fs), "force_n_frames": int(P.shape[0]),
    }


# ---------------------------------------------------------------------------------------------- entry points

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
    seqs_all = [_Seq(p) for p in preds]
    seqs_nonempty = [s for s in seqs_all if s.n_valid > 0]
    seqs = [s for s in seqs_nonempty if s.labelled]

    out: dict[str, Any] = {"n_sequences": len(seqs_all), "n_sequences_labelled": len(seqs),
                           "n_sequences_empty": len(seqs_all) - len(seqs_nonempty),
                           "n_frames": int(sum(s.n_valid for s in seqs_all)),
                           "n_sequences_touch_known": sum(s.touch is not None for s in seqs_all)}
    if seqs:
        vid_ok = {id(s): _video_correct(s) for s in seqs}
        out["acc_frame"], out["acc_frame_pooled"] = _acc_frame(seqs)
        out["acc_video"] = _mean(float(v) for v in vid_ok.values())
        per_action = {a: _breakdown(g, vid_ok) for a, g in _groups(seqs, "cls").items()}
        out["acc_video_macro"] = _mean(v["acc_video"] for v in per_action.values())
        out["chance"] = _mean(1.0 / len(s.obj_classes) for s in seqs)
        out["chance_all_classes"] = _mean(1.0 / len(s.p.class_names) for s in seqs)
        per_object = {}
        for o, g in _groups(seqs, "obj").items():
            b = _breakdown(g, vid_ok)
            b["acc_video_macro"] = _mean(per_action[a]["acc_video"] for a in dict.fromkeys(x.true_name for x in g))
            b["chance"] = _mean(1.0 / len(s.obj_classes) for s in g)
            per_object[o] = b
        out["per_object"], out["per_action"] = per_object, per_action
        out["acc_curve"], out["entropy_curve"] = _curves(seqs, cfg)
        out["acc_at_touch"] = _acc_at_touch(seqs, cfg)
        out["confusion"] = _confusion(seqs)
        out["acc_observed_curve"], auc = _observed(seqs, cfg)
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
    out.update(_forces(seqs_nonempty))
    out["config"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
    return _clean(out)


# ------------------------------------------------------------------------------------------------- aggregate

_SUMMED = ("n_sequences", "n_sequences_labelled", "n_sequences_empty", "n_frames", "n_sequences_touch_known")


def aggregate(fold_metrics: list[dict]) -> dict:
    """Combine per-fold ``evaluate`` dicts (e.g. the five leave-one-subject-out rounds).

    The result has the structure of one fold's dict with every number (scalar, curve point, matrix cell)
    replaced by its mean over the folds that have it (``None`` = not computable is skipped; a key missing
    from a fold is skipped too), so ``render_report`` / plots accept it unchanged. ``std`` mirrors the same
    tree with the population standard deviation (ddof = 0) over folds. Lists are averaged element-wise when
    all folds give the same shape (else ``None``); non-numeric leaves (class names, units) are kept when equal
    across folds. Counts are averaged like everything else (per-fold mean); ``totals`` gives the sums of the
    top-level counts and ``n_folds`` the number of folds. Note a mean of ratios: e.g. ``acc_video`` is the
    mean of the folds' accuracies, as in the paper ("all results were averaged over the five rounds").
    """
    if not fold_metrics:
        raise DataError("aggregate: no fold metrics given")
    mean = _agg(fold_metrics, np.mean)
    std = _agg(fold_metrics, np.std)
    mean = mean if isinstance(mean, dict) else {}
    mean["std"] = std
    mean["n_folds"] = len(fold_metrics)
    mean["totals"] = {k: int(sum(m.get(k) or 0 for m in fold_metrics)) for k in _SUMMED}
    return _clean(mean)


def _is_num(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float, np.number)) and not isinstance(v, bool))


def _agg(vals: list[Any], fn) -> Any:
    present = [v for v in vals if v is not None]
    if not present:
        return None
    if all(isinstance(v, dict) for v in present):
        keys: list[str] = []
        for v in present:
            keys += [k for k in v if k not in keys]
        return {k: _agg([v[k] for v in present if k in v], fn) for k in keys}
    if all(_is_num(v) for v in present):
        a = np.asarray(present, dtype=np.float64)
        return float(fn(a))
    if all(isinstance(v, list) for v in present):
        try:
            arr = np.asarray([np.asarray(v, dtype=np.float64) for v in present])  # None -> nan
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.dtype != object and arr.ndim >= 2:
            with np.errstate(invalid="ignore"), _quiet():
                r = np.nanmean(arr, 0) if fn is np.mean else np.nanstd(arr, 0)
            return r.tolist()
        if all(v == present[0] for v in present):
            return present[0]
        return None
    return present[0] if all(v == present[0] for v in present) else None


class _quiet:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *a):
        return self._w.__exit__(*a)
