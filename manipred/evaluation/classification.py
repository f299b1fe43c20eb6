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
        safe = np.maximum(idx, 0)
        ok = (idx >= 0) & s.valid[safe]
        acc = np.where(ok, s.correct[safe].astype(float), np.nan)
        ent = np.where(ok, s.ent[safe], np.nan)
        rows[id(s)] = (acc, ent, ent / s.log_k)

    def block(i: int, suffix: str = "") -> dict:
        """mean, count, per_object, per_action of the curves ``i``; ``suffix`` names all but the count (the
        normalised entropy has the entropy's count)."""
        mean, cnt = nanmean_rows([rows[id(s)][i] for s in used])
        return {"mean" + suffix: mean, "count": cnt, **{
            f"per_{name}{suffix}": {k: nanmean_rows([rows[id(s)][i] for s in g])[0]
                                    for k, g in group_by(used, by).items()}
            for name, by in (("object", "obj"), ("action", "cls"))}}

    head = {"x": x.tolist(), "touch_index": nb, "points_before": nb, "points_after": na,
            "n_sequences": len(used), "n_excluded_no_touch": len(seqs) - len(used)}
    return {**head, **block(0)}, {**head, "unit": "nats", **block(1), **block(2, "_norm")}


def acc_at_touch(seqs: list[Seq], offsets: Sequence[int]) -> dict:
    """Accuracy at frame touch + offset, for each offset."""
    keys = [str(o) for o in offsets]
    used = [s for s in seqs if s.touch is not None]
    vals: dict[int, dict[str, float]] = {}
    n_clamped, n_masked = np.zeros(len(keys), int), np.zeros(len(keys), int)
    for s in used:
        f = s.touch + np.asarray(offsets, int)
        n_clamped += (f < 0) | (f >= s.T)
        f = np.clip(f, 0, s.T - 1)
        n_masked += ~s.valid[f]
        vals[id(s)] = dict(zip(keys, np.where(s.valid[f], s.correct[f], np.nan).tolist()))

    def summary(g: list[Seq]) -> dict:
        return {k: mean_of(vals[id(s)][k] for s in g) for k in keys}

    def counts(g: list[Seq]) -> dict:
        return {k: int(sum(not np.isnan(vals[id(s)][k]) for s in g)) for k in keys}

    return {"offsets": list(offsets), "all": summary(used), "n": counts(used),
            "n_clamped": dict(zip(keys, n_clamped.tolist())), "n_masked": dict(zip(keys, n_masked.tolist())),
            "n_excluded_no_touch": len(seqs) - len(used),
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
    curve = {"x": q.tolist(), "mean": mean, "count": cnt, "per_object": po}
    return curve, {"all": mean_of(mean), "per_object": {o: mean_of(c) for o, c in po.items()}}  # None: NaN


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
        rows = (cm.sum(1) + other)[:, None]
        norm = np.where(rows > 0, cm / np.maximum(rows, 1), np.nan)
        out[o] = {"classes": classes, "matrix": cm.tolist(), "other": other.tolist(),
                  "normalized": plain(norm)}
    return out
