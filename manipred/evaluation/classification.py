"""The classification metrics of ``evaluate``: frame and video accuracy, the touch-aligned accuracy and entropy
curves, accuracy at the touching point and over the fraction observed, and the confusion matrices."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from manipred.evaluation.scores import aligned_axis, aligned_indices, video_scores
from manipred.evaluation.sequences import Seq, group_by, mean_of, nanmean_rows, plain


def acc_frame(seqs: list[Seq]) -> tuple[float | None, float | None]:
    """(per-sequence averaged, pooled) frame accuracy."""
    per_seq = [float(s.correct[s.valid].mean()) for s in seqs]
    n = sum(s.n_valid for s in seqs)
    pooled = sum(int(s.correct[s.valid].sum()) for s in seqs) / n if n else None
    return mean_of(per_seq), pooled


def video_pred(s: Seq) -> str:
    return s.p.class_names[int(np.argmax(video_scores(s.p.probs, s.valid)))]


def video_correct(s: Seq) -> bool:
    return video_pred(s) == s.true_name


def breakdown(seqs: list[Seq], vid_ok: dict[int, bool]) -> dict:
    af, afp = acc_frame(seqs)
    return {"acc_frame": af, "acc_frame_pooled": afp,
            "acc_video": mean_of(float(vid_ok[id(s)]) for s in seqs),
            "n_sequences": len(seqs), "n_frames": sum(s.n_valid for s in seqs)}


def curves(seqs: list[Seq], nb: int, na: int) -> tuple[dict, dict]:
    """Touch-aligned accuracy and entropy curves, ``nb`` points before the touching point, ``na`` from it."""
    x = aligned_axis(nb, na)
    used = [s for s in seqs if s.touch is not None]
    rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for s in used:
        idx = aligned_indices(s.T, s.touch, nb, na)
        ok = idx >= 0
        safe = np.where(ok, idx, 0)
        ok &= s.valid[safe]
        acc = np.where(ok, s.correct[safe].astype(float), np.nan)
        ent = np.where(ok, s.ent[safe], np.nan)
        rows[id(s)] = (acc, ent, ent / s.log_k)

    def block(i: int) -> tuple[list, list, dict, dict]:
        mean, cnt = nanmean_rows([rows[id(s)][i] for s in used])
        po = {o: nanmean_rows([rows[id(s)][i] for s in g])[0] for o, g in group_by(used, "obj").items()}
        pa = {a: nanmean_rows([rows[id(s)][i] for s in g])[0] for a, g in group_by(used, "cls").items()}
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


def acc_at_touch(seqs: list[Seq], offsets: Sequence[int]) -> dict:
    """Accuracy at frame touch + offset, for each offset."""
    keys = [str(o) for o in offsets]
    used = [s for s in seqs if s.touch is not None]
    vals: dict[int, dict[str, float]] = {}
    n_clamped, n_masked = dict.fromkeys(keys, 0), dict.fromkeys(keys, 0)
    for s in used:
        v = {}
        for o, k in zip(offsets, keys):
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

    def summary(g: list[Seq]) -> dict:
        return {k: mean_of(vals[id(s)][k] for s in g) for k in keys}

    def counts(g: list[Seq]) -> dict:
        return {k: int(sum(not np.isnan(vals[id(s)][k]) for s in g)) for k in keys}

    return {"offsets": list(offsets), "all": summary(used), "n": counts(used),
            "n_clamped": n_clamped, "n_masked": n_masked, "n_excluded_no_touch": len(seqs) - len(used),
            "per_object": {o: summary(g) for o, g in group_by(used, "obj").items()},
            "per_object_n": {o: counts(g) for o, g in group_by(used, "obj").items()},
            "per_action": {a: summary(g) for a, g in group_by(used, "cls").items()}}


def observed_row(s: Seq, P: int) -> np.ndarray:
    """Whether the last observed frame is right (NaN: masked) at the fractions observed j / P, j = 1..P."""
    f = np.clip(np.ceil(np.arange(1, P + 1) / P * s.T).astype(int) - 1, 0, s.T - 1)
    return np.where(s.valid[f], s.correct[f].astype(float), np.nan)


def observed(seqs: list[Seq], P: int) -> tuple[dict, dict]:
    """Accuracy at the last observed frame for ``P`` equally spaced fractions observed, and its area."""
    q = np.arange(1, P + 1) / P
    rows = {id(s): observed_row(s, P) for s in seqs}
    mean, cnt = nanmean_rows([rows[id(s)] for s in seqs])
    po = {o: nanmean_rows([rows[id(s)] for s in g])[0] for o, g in group_by(seqs, "obj").items()}

    def auc(curve: list) -> float | None:
        return mean_of(np.nan if v is None else v for v in curve)

    curve = {"x": q.tolist(), "mean": mean, "count": cnt, "per_object": po}
    return curve, {"all": auc(mean), "per_object": {o: auc(c) for o, c in po.items()}}


def confusion(seqs: list[Seq]) -> dict:
    out = {}
    for o, g in group_by(seqs, "obj").items():
        classes = list(dict.fromkeys(c for s in g for c in s.obj_classes))
        index = {c: i for i, c in enumerate(classes)}
        K = len(classes)
        cm, other = np.zeros((K, K), int), np.zeros(K, int)
        for s in g:
            t, p = index[s.true_name], video_pred(s)
            if p in index:
                cm[t, index[p]] += 1
            else:
                other[t] += 1
        rows = cm.sum(1) + other
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = np.where(rows[:, None] > 0, cm / np.maximum(rows[:, None], 1), np.nan)
        out[o] = {"classes": classes, "matrix": cm.astype(int).tolist(), "other": other.tolist(),
                  "normalized": plain(norm)}
    return out
