"""Score a human study: humans (H) per object / action / offset / set with Wilson 95% intervals, and a model run
(C) on the same segments (Markdown + the paper's C-vs-H bar plot). Every answered trial counts once.

The model's answer to a segment is the argmax over the object's actions of its probabilities at the segment's
cut frame: the causal output there has seen exactly the frames the segment shows. Segments whose sequence is not
in the run or whose cut frame is masked are left out of C (``coverage``), and ``H∩C`` (the humans on the covered
segments only) keeps the comparison on the same segments.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from manipred.core.contract import class_name, load_predictions, split_class
from manipred.core.errors import DataError
from manipred.core.io import atomic_path
from manipred.data.reads import read_text
from manipred.apps.humanstudy.make import load_study

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float | None, float | None, float | None]:
    """Proportion ``k/n`` and its Wilson score interval; ``(None, None, None)`` for ``n == 0``."""
    if n <= 0:
        return None, None, None
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, min(p, centre - half))
    hi = 1.0 if k == n else min(1.0, max(p, centre + half))
    return p, lo, hi


def _cell(k: int, n: int) -> dict:
    p, lo, hi = wilson(k, n)
    return {"correct": int(k), "n": int(n), "acc": p, "ci_low": lo, "ci_high": hi}


def newcombe_diff(a: dict, b: dict) -> dict:
    """``b.acc - a.acc`` with Newcombe's hybrid (Wilson-based) 95% interval (method 10)."""
    if not a["n"] or not b["n"]:
        return {"diff": None, "ci_low": None, "ci_high": None}
    d = b["acc"] - a["acc"]
    lo = d - math.sqrt((b["acc"] - b["ci_low"]) ** 2 + (a["ci_high"] - a["acc"]) ** 2)
    hi = d + math.sqrt((b["ci_high"] - b["acc"]) ** 2 + (a["acc"] - a["ci_low"]) ** 2)
    return {"diff": d, "ci_low": lo, "ci_high": hi}


def load_responses(study: dict, paths: Sequence[str | Path]) -> list[dict]:
    """All answered trials, checked against the design; each row gets ``participant`` and ``design``."""
    if not paths:
        raise DataError("no responses files given")
    designs = {p["id"]: {t["trial"]: t for t in p["trials"]} for p in study["participants"]}
    seen: dict[str, str] = {}
    rows = []
    for path in paths:
        path = Path(path)
        try:
            doc = json.loads(read_text(path, missing="responses file does not exist"))
        except json.JSONDecodeError as e:
            raise DataError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(doc, dict) or doc.get("kind") != "manipred-humanstudy-responses":
            raise DataError(f"{path}: not a responses file of the study page")
        if doc.get("study_id") != study["study_id"]:
            raise DataError(f"{path}: responses to study {doc.get('study_id')!r}, but this study is "
                            f"{study['study_id']!r} (made again since?)")
        did = doc.get("design")
        if did not in designs:
            raise DataError(f"{path}: participant design {did!r} is not in the study")
        if did in seen:
            raise DataError(f"{path}: a second responses file for participant {did} (first: {seen[did]})")
        seen[did] = str(path)
        done = set()
        for i, r in enumerate(doc.get("responses") or []):
            where = f"{path} response {i + 1}"
            t = designs[did].get(r.get("trial"))
            if t is None or r.get("segment") != t["segment"]:
                raise DataError(f"{where}: trial {r.get('trial')!r} / segment {r.get('segment')!r} is not in "
                                f"{did}'s design")
            if r["trial"] in done:
                raise DataError(f"{where}: trial {r['trial']} answered twice")
            done.add(r["trial"])
            if r.get("correct_answer") not in (None, t["action"]):
                raise DataError(f"{where}: correct_answer {r.get('correct_answer')!r} but the design says "
                                f"{t['action']!r}")
            acts = study["actions"][t["object"]]
            if r.get("answer") not in acts:
                raise DataError(f"{where}: answer {r.get('answer')!r} is not one of {t['object']}'s actions "
                                f"({', '.join(acts)})")
            rt = r.get("rt_ms")
            rows.append({"participant": str(doc.get("participant") or did), "design": did, "trial": t["trial"],
                         "segment": t["segment"], "seq_id": t["seq_id"], "object": t["object"],
                         "action": t["action"], "offset": int(t["offset"]), "set": int(t["set"]),
                         "answer": r["answer"], "correct": r["answer"] == t["action"],
                         "rt_ms": float(rt) if isinstance(rt, (int, float)) else None})
    return rows


def model_answers(study: dict, run: str | Path, segments: Sequence[str]) -> tuple[dict[str, bool], dict]:
    """``{segment id: model correct}`` for the segments covered by the run, and a coverage summary."""
    run = Path(run)
    path = run / "predictions.npz" if run.is_dir() else run
    if not path.is_file():
        raise DataError(f"{path}: missing (--model wants a run directory with predictions.npz)")
    try:
        preds = {p.seq_id: p for p in load_predictions(path)}
    except (OSError, ValueError, KeyError) as e:
        raise DataError(f"{path}: not a readable predictions file ({e})") from None
    out: dict[str, bool] = {}
    missing, masked, touch_diff = [], [], []
    for sid in segments:
        seg = study["segments"][sid]
        p = preds.get(seg["seq_id"])
        if p is None:
            missing.append(seg["seq_id"])
            continue
        cut = int(seg["cut_frame"])
        n_seq = seg.get("seq_n_frames")
        if n_seq is not None and p.n_frames != int(n_seq):
            raise DataError(f"{path}: {seg['seq_id']!r} has {p.n_frames} predicted frames but the study's "
                            f"dataset has {n_seq} (a run on another dataset?)")
        if cut >= p.n_frames:
            raise DataError(f"{path}: {seg['seq_id']!r} has {p.n_frames} predicted frames, no frame {cut}")
        if not p.mask[cut]:
            masked.append(seg["seq_id"])
            continue
        if p.touch_frame >= 0 and p.touch_frame != seg["touch_frame"]:
            touch_diff.append(seg["seq_id"])
        idx = [i for i, c in enumerate(p.class_names) if split_class(c)[0] == seg["object"]]
        if not idx:
            raise DataError(f"{path}: the run has no class of object {seg['object']!r} "
                            f"(classes: {', '.join(p.class_names[:8])}...)")
        best = p.class_names[idx[int(np.argmax(p.probs[cut, idx]))]]
        out[sid] = best == class_name(seg["object"], seg["action"])
    cov = {"run": str(path), "segments": len(segments), "covered": len(out),
           "missing_sequences": sorted(set(missing)), "masked_cut_frames": len(masked),
           "touch_frame_differs": sorted(set(touch_diff))}
    return out, cov


def score_study(folder: str | Path, responses: Sequence[str | Path], model: str | Path | None = None) -> dict:
    """Every table of the report as plain JSON (see the module docstring)."""
    study = load_study(folder)
    rows = load_responses(study, responses)
    objects = list(study["settings"]["objects"])
    offsets = [int(o) for o in study["settings"]["offsets"]]
    sets = int(study["settings"]["sets"])

    def tally(pred, items=rows) -> dict:
        hits = [r["correct"] for r in items if pred(r)]
        return _cell(sum(hits), len(hits))

    def per_offset(pred, items=rows) -> dict:  # the items where pred holds: all, and at each offset
        return {"all": tally(pred, items),
                **{str(f): tally(lambda r, f=f: pred(r) and r["offset"] == f, items) for f in offsets}}

    res: dict = {"study_id": study["study_id"], "name": study.get("name"), "objects": objects,
                 "offsets": offsets, "sets": sets, "feedback": bool(study["settings"]["feedback"]),
                 "participants": sorted({r["design"] for r in rows}), "n_trials": len(rows),
                 "chance": {o: 1.0 / len(study["actions"][o]) for o in objects}}
    res["overall"] = tally(lambda r: True)
    res["by_offset"] = {str(f): tally(lambda r, f=f: r["offset"] == f) for f in offsets}
    res["by_object"] = {o: per_offset(lambda r, o=o: r["object"] == o) for o in objects}
    res["by_action"] = {o: {a: per_offset(lambda r, o=o, a=a: r["object"] == o and r["action"] == a)
                            for a in study["actions"][o]} for o in objects}
    rts = [r["rt_ms"] for r in rows if r["rt_ms"] is not None]
    res["rt_ms_median"] = float(np.median(rts)) if rts else None
    if sets > 1:
        res["by_set"] = {o: {str(s): per_offset(lambda r, o=o, s=s: r["object"] == o and r["set"] == s)
                             for s in range(1, sets + 1)} for o in objects}
        res["learning"] = {o: {key: newcombe_diff(res["by_set"][o]["1"][key], res["by_set"][o][str(sets)][key])
                               for key in ["all", *map(str, offsets)]} for o in objects}
    if model is not None:
        answers, cov = model_answers(study, model, sorted({r["segment"] for r in rows}))
        segs = [{**study["segments"][s], "correct": c} for s, c in answers.items()]  # each shown segment once
        res["model"] = {"coverage": cov, "by_object": {o: per_offset(lambda g, o=o: g["object"] == o, segs)
                                                       for o in objects},
                        "humans_on_covered": {o: per_offset(lambda r, o=o: r["object"] == o and r["segment"] in answers)
                                              for o in objects}}
    return res


def _fmt(c: dict) -> str:
    if not c or not c["n"]:
        return "—"
    return f"{100 * c['acc']:.0f}% [{100 * c['ci_low']:.0f}–{100 * c['ci_high']:.0f}] (n={c['n']})"


def _off(f) -> str:
    return f"{int(f):+d}" if int(f) else "0"


def _row(label: str, cells: dict, offs, fmt=_fmt) -> str:
    return f"| {label} | " + " | ".join(fmt(cells[str(f)]) for f in offs) + f" | {fmt(cells['all'])} |"


def markdown(res: dict) -> str:
    offs = res["offsets"]
    head = "| " + " | ".join(_off(f) for f in offs) + " | all |"
    sep = "|" + "---|" * (len(offs) + 1)
    L = [f"# Human study: {res['name']}", "",
         f"Study `{res['study_id']}` · {len(res['participants'])} participant(s) · {res['n_trials']} answered "
         f"trial(s) · feedback: {'yes' if res['feedback'] else 'no'} · median response time: "
         + (f"{res['rt_ms_median']:.0f} ms" if res["rt_ms_median"] is not None else "—"), "",
         "Accuracy with Wilson 95% intervals; columns are frame offsets from the touching point (the segment "
         "ends there). Chance: " + ", ".join(f"{o} {100 * c:.0f}%" for o, c in res["chance"].items()) + ".", "",
         "## Humans (H) per object and offset", "", "| object " + head, "|---" + sep]
    L += [_row(o, res["by_object"][o], offs) for o in res["objects"]]
    L.append(_row("**all**", {**res["by_offset"], "all": res["overall"]}, offs))
    L += ["", "## Humans per action", "", "| object | action " + head, "|---|---" + sep]
    L += [_row(f"{o} | {a}", c, offs) for o in res["objects"] for a, c in res["by_action"][o].items()]
    if "by_set" in res:
        L += ["", "## Learning across sets (feedback)", "", "| object | set " + head, "|---|---" + sep]
        for o in res["objects"]:
            L += [_row(f"{o} | {s}", c, offs) for s, c in res["by_set"][o].items()]
            L.append(_row(f"{o} | {res['sets']} − 1", res["learning"][o], offs, _fmt_diff))
        L += ["", "Last row per object: accuracy of the last set minus the first, Newcombe 95% interval "
                  "(an interval above 0 means learning)."]
    if "model" in res:
        m, cov = res["model"], res["model"]["coverage"]
        full = cov["covered"] == cov["segments"]
        L += ["", "## Model (C) vs humans (H) on the same segments", "",
              f"Model: `{cov['run']}` — the per-frame prediction at each segment's cut frame (argmax over the "
              f"object's actions), each distinct segment the humans saw counted once; covers {cov['covered']} of "
              f"{cov['segments']} segments."]
        if not full:
            L.append(f"Segments of {len(cov['missing_sequences'])} sequence(s) not in the run"
                     + (f" and {cov['masked_cut_frames']} with a masked cut frame" if cov["masked_cut_frames"] else "")
                     + " are left out of C; `H∩C` is the humans on the covered segments only.")
        if cov["touch_frame_differs"]:
            L.append(f"Note: the run's touch frame differs from the study's for {len(cov['touch_frame_differs'])} "
                     f"sequence(s).")
        L += ["", "| object | who " + head, "|---|---" + sep]
        for o in res["objects"]:
            rows = [("H", res["by_object"][o]), *([] if full else [("H∩C", m["humans_on_covered"][o])]),
                    ("C", m["by_object"][o])]
            L += [_row(f"{o} | {who}", c, offs) for who, c in rows]
    return "\n".join(L) + "\n"


def _fmt_diff(d: dict) -> str:
    if d["diff"] is None:
        return "—"
    return f"{100 * d['diff']:+.0f} pp [{100 * d['ci_low']:+.0f}, {100 * d['ci_high']:+.0f}]"


def plot(res: dict, path: str | Path) -> Path:
    """The paper's C-vs-H figure: one panel per object, bars for H (and C) at each offset, Wilson error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs, offs = res["objects"], res["offsets"]
    series = [*([("C", res["model"]["by_object"], "#2f6fd6")] if "model" in res else []),
              ("H", res["by_object"], "#d9822b")]
    fig, axes = plt.subplots(1, len(objs), figsize=(3.4 * len(objs) + 0.6, 3.4), squeeze=False, sharey=True)
    width = 0.8 / len(series)
    x = np.arange(len(offs))
    for ax, o in zip(axes[0], objs):
        for j, (name, table, colour) in enumerate(series):
            cells = [table[o][str(f)] for f in offs]
            acc = [c["acc"] if c["n"] else 0.0 for c in cells]
            lo = [max(0.0, c["acc"] - c["ci_low"]) if c["n"] else 0.0 for c in cells]
            hi = [max(0.0, c["ci_high"] - c["acc"]) if c["n"] else 0.0 for c in cells]
            ax.bar(x + (j - (len(series) - 1) / 2) * width, acc, width, yerr=[lo, hi],
                   color=colour, label=name, capsize=2, error_kw={"elinewidth": 0.8})
        ax.axhline(res["chance"][o], color="0.4", ls="--", lw=0.8)
        ax.set_title(o)
        ax.set_xticks(x, [_off(f) for f in offs])
        ax.set_xlabel("frames from touching point")
        ax.set_ylim(0, 1.05)
    axes[0][0].set_ylabel("accuracy")
    axes[0][-1].legend(loc="upper left", fontsize=8, frameon=False)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path
