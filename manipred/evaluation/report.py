"""Markdown reports from ``evaluate`` / ``aggregate`` dicts, laid out like the paper's tables."""
from __future__ import annotations

from typing import Any

from manipred.core.contract import FINGERS, split_class

DASH = "–"


def _num(v: Any, digits: int = 3, std: Any = None, scale: int = 1, unit: str = "") -> str:
    if v is None:
        return DASH
    s = f"{scale * v:.{digits}f}{unit}"
    return s + f" ± {scale * std:.{digits}f}" if isinstance(std, (int, float)) else s


def _pct(v: Any, std: Any = None) -> str:
    return _num(v, 1, std, 100, "%")


def _int(v: Any) -> str:
    if v is None:
        return DASH
    return str(int(v)) if float(v).is_integer() else f"{v:.1f}"


def _table(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    sep = ["---:" if a == "r" else ":---" for a in align or ["l"] + ["r"] * (len(header) - 1)]
    return "\n".join("| " + " | ".join(r) + " |" for r in [header, sep, *rows])


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def _union(ms: list[dict], *path: str) -> list:
    """The keys (or list items) at ``path`` over all the runs, in order of first appearance."""
    return list(dict.fromkeys(k for m in ms for k in (_get(m, *path) or {})))


def _grouped(names: list[str], row, width: int) -> list[list[str]]:
    """``row(name)`` for each "object/action" name, with a blank row between objects."""
    rows, last = [], None
    for name in names:
        obj = split_class(name)[0]
        if last is not None and obj != last:
            rows.append([""] * width)
        last = obj
        rows.append(row(name))
    return rows


def offset_label(o: Any) -> str:
    o = int(o)
    return f"{o:+d}" if o else "0"


def touch_coverage(m: dict) -> str | None:
    """"Touch-aligned metrics: touch frame known for K of N sequences ..." (fold sums for an aggregate);
    ``None`` for metrics written before the count existed."""
    tot = m.get("totals") or m
    n, k = tot.get("n_sequences"), tot.get("n_sequences_touch_known")
    if n is None or k is None:
        return None
    n, k = int(n), int(k)
    rest = "" if k == n else (" (the accuracy-over-time curves, accuracy at the touching point and time to "
                              "reliable cover only those; metrics over the fraction observed cover all)")
    return f"Touch-aligned metrics: touch frame known for {k} of {n} sequences{rest}."


def rule_text(rule: Any) -> str:
    """A decision rule record in a few words, e.g. ``threshold (top ≥ 0.83 for k = 2)``."""
    if not isinstance(rule, dict) or not rule.get("name"):
        return "stability rule"
    name, k, th = rule["name"], rule.get("k"), rule.get("threshold")
    what = {"stable": "top prob.", "teaser": "2nd-tier P(right)"}.get(name, rule.get("confidence") or "confidence")
    temp = rule.get("temperature")
    t = f", T = {_num(temp, 2)}" if isinstance(temp, (int, float)) and temp != 1 else ""
    gate = rule.get("min_frames")
    g = f", after >= {_int(gate)} frames" if isinstance(gate, int) and gate > 0 else ""
    return f"{name} ({what} ≥ {_num(th, 3)} for k = {_int(k)}{g}{t})" if th is not None and k is not None else name


def _ci(metrics: dict, key: str, pct: bool) -> str:
    """" [low, high]" of the metric's 95 % CI, or ""."""
    ci = _get(metrics, "ci95", key)
    if not isinstance(ci, list) or len(ci) != 2 or None in ci:
        return ""
    return f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if pct else f" [{ci[0]:.3f}, {ci[1]:.3f}]"


def render_report(metrics: dict, title: str, config_text: str | None = None, plots: bool = True) -> str:
    """One run (or an ``aggregate``, values "± std" over folds) as Markdown laid out like the paper's tables.
    ``plots``: whether the run wrote ``plots/`` (the text points at a figure only if it exists)."""
    m, sd = metrics, metrics.get("std") or {}
    out = [f"# {title}", ""]
    if m.get("untrained"):  # a fit that trained zero steps, asked for: never to be read as a model's result
        out = [f"# {title}: UNTRAINED weights (trained zero steps, fit --eval_untrained), not a trained model", ""]
    if "n_folds" in m:
        out += [f"Mean over {m['n_folds']} folds (± population std over folds).", ""]
    if isinstance(m.get("n_seeds"), int) and m["n_seeds"] > 1:
        out += [f"Headline values: the mean over {m['n_seeds']} seeds.", ""]

    def cell(*path: str, pct: bool = False) -> str:
        """The value at ``path``, with its "± std" and (a headline metric) its 95 % CI."""
        v, s = _get(m, *path), _get(sd, *path)
        return (_pct(v, s) if pct else _num(v, 3, s)) + _ci(m, path[-1], pct)

    tot = m.get("totals") or {}
    rows = [["Sequences" + (" (all folds)" if tot else ""), _int(tot.get("n_sequences", m.get("n_sequences")))],
            ["Valid frames" + (" (all folds)" if tot else ""), _int(tot.get("n_frames", m.get("n_frames")))],
            ["Video accuracy (Avg. over classes)", cell("acc_video_macro", pct=True)],
            ["Video accuracy (over sequences)", cell("acc_video", pct=True)],
            ["Frame accuracy", cell("acc_frame", pct=True)],
            ["Chance", _pct(m.get("chance"))],
            ["AUC accuracy vs observed", cell("auc_observed")],
            [f"Decision accuracy ({rule_text(_get(m, 'decision', 'rule'))})", cell("decision", "acc", pct=True)],
            ["Earliness", cell("earliness")],
            ["HM(acc, 1 − earliness)", cell("hm")],
            ["AUC accuracy vs earliness", cell("decision_curve", "auc")],
            ["ECE (per frame)", cell("ece")]]
    if "force_mae" in m:
        rows += [["Force MAE", cell("force_mae")], ["Force RMSE", cell("force_rmse")],
                 ["Force Pearson r", cell("force_r")]]
    out += ["## Summary", "", _table(["Metric", "Value"], rows), ""]
    if m.get("ci95"):
        out += [f"[low, high]: 95 % confidence interval ({m.get('ci95_method') or 'bootstrap'}; percentile "
                "interval).", ""]
    cov = touch_coverage(m)
    out += [cov, ""] if cov else []

    pa = m.get("per_action") or {}
    if pa:
        def action_row(name: str) -> list[str]:
            v, s = pa[name], _get(sd, "per_action", name) or {}
            return [name, _pct(v.get("acc_video"), s.get("acc_video")), _pct(v.get("acc_frame"), s.get("acc_frame")),
                    _int(v.get("n_sequences"))]

        rows = _grouped(list(pa), action_row, 4)
        rows.append(["**Avg.**", _pct(m.get("acc_video_macro"), sd.get("acc_video_macro")),
                     _pct(m.get("acc_frame"), sd.get("acc_frame")), _int(m.get("n_sequences_labelled"))])
        out += ["## Classification accuracy per object/action", "",
                _table(["Object/Action", "Video acc.", "Frame acc.", "n"], rows), ""]

    po = m.get("per_object") or {}
    if po:
        rows = [[o, _pct(v.get("acc_video_macro"), _get(sd, "per_object", o, "acc_video_macro")),
                 _pct(v.get("acc_frame"), _get(sd, "per_object", o, "acc_frame")),
                 _num(_get(m, "auc_observed_per_object", o)), _pct(v.get("chance")), _int(v.get("n_sequences"))]
                for o, v in po.items()]
        rows.append(["**Avg.**", _pct(m.get("acc_video_macro")), _pct(m.get("acc_frame")),
                     _num(m.get("auc_observed")), _pct(m.get("chance")), _int(m.get("n_sequences_labelled"))])
        out += ["## Accuracy per object", "",
                _table(["Object", "Video acc.", "Frame acc.", "AUC observed", "Chance", "n"], rows), ""]

    at = m.get("acc_at_touch") or {}
    if at.get("offsets"):
        keys = [str(int(o)) for o in at["offsets"]]
        hdr = ["Object"] + [f"{offset_label(k)} frames" for k in keys]
        rows = [[o] + [_pct(v.get(k), _get(sd, "acc_at_touch", "per_object", o, k)) for k in keys]
                for o, v in (at.get("per_object") or {}).items()]
        rows.append(["**All**"] + [_pct(_get(at, "all", k), _get(sd, "acc_at_touch", "all", k)) for k in keys])
        rows.append(["n"] + [_int(_get(at, "n", k)) for k in keys])
        clamped = ", ".join(f"{offset_label(k)}: {_int(_get(at, 'n_clamped', k))}" for k in keys)
        offs = ", ".join(offset_label(k) for k in keys)
        out += ["## Accuracy at the touching point", "",
                f"Per-frame prediction at {offs} frames from the touching point (sequences whose offset "
                f"falls outside the video are clamped to its first/last frame: {clamped}; sequences without "
                f"touch frame: {_int(at.get('n_excluded_no_touch'))}).", "",
                _table(hdr, rows), ""]

    dec, ttr = m.get("decision") or {}, m.get("time_to_reliable") or {}
    if dec:
        cur = m.get("decision_curve") or {}

        def decision_row(name: str, v: dict, auc: Any, t: dict) -> list[str]:
            return [name, _pct(v.get("acc")), _num(v.get("earliness")), _num(v.get("hm")),
                    _pct(v.get("fraction_decided")), _num(auc), _num(t.get("mean"), 1), _num(t.get("median"), 1)]

        rows = [decision_row(o, v, _get(cur, "per_object", o, "auc"), _get(ttr, "per_object", o) or {})
                for o, v in (dec.get("per_object") or {}).items()]
        rows.append(decision_row("**All**", dec, cur.get("auc"), ttr))
        tun = m.get("tuning") or {}
        how = (f" Tuned on out-of-fold predictions of {_int(tun.get('k_inner'))} inner models of the training fold "
               f"({_int(tun.get('n_sequences'))} sequences, objective {tun.get('objective')}"
               + (f", α = {_num(tun.get('alpha'), 2)}" if tun.get("objective") == "cost" else "")
               + (f", the latest setting within {_num(tun.get('tolerance'), 2)} standard errors of the best"
                  if tun.get("select") == "conservative" else "")
               + f"; there: HM {_num(_get(tun, 'on_tuning_data', 'hm'))})." if tun.get("k_inner") else "")
        out += ["## Early prediction", "",
                f"Decision rule: {rule_text(dec.get('rule'))}.{how} The curve AUC is the area under decision "
                f"accuracy vs earliness when the rule's {cur.get('param', 'threshold')} is swept on these test "
                f"predictions (display only; the operating point above is the tuned one"
                f"{'; `plots/decision_curve.png`' if plots else ''}). "
                f"Time to reliable = decision frame − touching point (frames); "
                f"quantiles 10/25/75/90%: {_num(ttr.get('q10'), 1)} / {_num(ttr.get('q25'), 1)} / "
                f"{_num(ttr.get('q75'), 1)} / {_num(ttr.get('q90'), 1)}; never decided: "
                f"{_int(ttr.get('n_never_decided'))}.", "",
                _table(["Object", "Decision acc.", "Earliness", "HM", "Decided", "Curve AUC", "TTR mean",
                        "TTR median"], rows),
                ""]

    if "force_mae_per_finger" in m:
        fing = m["force_mae_per_finger"] or {}
        out += ["## Force estimation", "", "Average error of estimated force for each finger (normalised "
                "forces, mean absolute error over frames):", "",
                _table([""] + [f.capitalize() for f in fing],
                       [["Avg."] + [_num(v, 3, _get(sd, "force_mae_per_finger", f)) for f, v in fing.items()]]), ""]
        by_obj: dict[str, list[tuple[str, Any]]] = {}
        for name, v in (m.get("force_mae_per_action") or {}).items():
            o, a = split_class(name)
            by_obj.setdefault(o, []).append((a, v))
        if by_obj:
            width = max(len(v) for v in by_obj.values())
            rows = [[o] + [f"{a}: {_num(v)}" for a, v in acts] + [""] * (width - len(acts))
                    for o, acts in by_obj.items()]
            out += ["Average error of estimated force for each action:", "",
                    _table(["Object"] + [f"Action {i + 1}" for i in range(width)], rows), ""]

    if config_text:
        out += ["## Configuration", "", "```", config_text.rstrip("\n"), "```", ""]
    return "\n".join(out)


_HEADLINE_ROWS = {"acc_frame": ("Frame accuracy", True), "acc_video": ("Video accuracy", True),
                  "hm": ("HM", False), "earliness": ("Earliness", False), "auc_observed": ("AUC observed", False),
                  "force_mae": ("Force MAE", False)}


def differences(runs: list[tuple[str, Any]]) -> list[str]:
    """The "Differences" block: every run against the first, paired over their shared (fold, seed) units and
    sequences (``manipred.evaluation.paired``). ``runs``: (name, units or None when it has no predictions)."""
    from manipred.evaluation.paired import ALPHA, compare, verdict
    from manipred.evaluation.stats import REPLICATES

    (name_a, ua), out = runs[0], ["## Differences", ""]
    for name_b, ub in runs[1:]:
        head = f"### {name_b} − {name_a}"
        missing = [n for n, u in ((name_a, ua), (name_b, ub)) if u is None]
        if missing:
            out += [head, "", f"No paired comparison: {' and '.join(missing)} has no predictions.npz.", ""]
            continue
        res = compare(ua, ub)
        if not res:
            out += [head, "", f"No paired comparison: {name_a} and {name_b} share no (fold, seed) unit with common "
                    "sequences (different folds, seeds or data).", ""]
            continue
        first = next(iter(res.values()))
        rows = []
        for k, r in res.items():
            label, pct = _HEADLINE_ROWS[k]
            val = _pct if pct else _num
            signed = (lambda v: f"{100 * v:+.1f}") if pct else (lambda v: f"{v:+.3f}")
            ci = f"[{signed(r['ci95'][0])}, {signed(r['ci95'][1])}]" if r["ci95"] else DASH
            rows.append([label, val(r["a"]), val(r["b"]), signed(r["delta"]) + (" pts" if pct else ""), ci,
                         f"{r['p']:.3g}", verdict(name_a, name_b, r)])
        out += [head, "",
                f"Paired over the {first['n_units']} (fold, seed) unit(s) and {first['n_sequences']} sequences both "
                f"runs have. Δ = {name_b} − {name_a}; 95 % CI: paired bootstrap over those units and sequences "
                f"({REPLICATES} replicates); p: two-sided paired permutation test swapping the two runs' results "
                f"per sequence ({first['p_method']}); a verdict other than none needs p < {ALPHA} and a CI without 0. "
                "Lower is better for earliness and force MAE.", "",
                _table(["Metric", name_a, name_b, "Δ", "95 % CI of Δ", "p", "Verdict"], rows,
                       ["l", "r", "r", "r", "r", "r", "l"]), ""]
    return out


def compare_runs(runs: list[tuple[str, dict]], units: list | None = None) -> str:
    """Several runs side by side, one column each, as the paper's SVM / HMM / LSTM-HOG / LSTM-VGG16 table.
    ``units``: per run its (fold, seed) units (``load_run_units``; None without predictions): with two runs
    or more, a "Differences" block compares every run with the first."""
    names = [n for n, _ in runs]
    ms = [m for _, m in runs]
    hdr = ["Object/Action"] + names
    blocks: list[str] = []

    actions = _union(ms, "per_action")
    if actions:
        rows = _grouped(actions, lambda a: [a] + [_pct(_get(m, "per_action", a, "acc_video")) for m in ms], len(hdr))
        rows.append(["**Avg.**"] + [_pct(m.get("acc_video_macro")) for m in ms])
        blocks += ["## Classification accuracy", "", _table(hdr, rows), ""]

    objects = _union(ms, "per_object")
    if objects:
        rows = [[o] + [_pct(_get(m, "per_object", o, "acc_video_macro")) for m in ms] for o in objects]
        rows.append(["**Avg.**"] + [_pct(m.get("acc_video_macro")) for m in ms])
        blocks += ["## Accuracy per object", "", _table(["Object"] + names, rows), ""]

    offsets = [int(o) for o in _union(ms, "acc_at_touch", "offsets")]
    if offsets:
        rows = [[f"{offset_label(o)} frames"] + [_pct(_get(m, "acc_at_touch", "all", str(o))) for m in ms]
                for o in offsets]
        blocks += ["## Accuracy at the touching point", "", _table(["Offset"] + names, rows), ""]

    rows = [["Frame accuracy"] + [_pct(m.get("acc_frame")) for m in ms],
            ["Video accuracy (over sequences)"] + [_pct(m.get("acc_video")) for m in ms],
            ["AUC observed"] + [_num(m.get("auc_observed")) for m in ms],
            ["Decision accuracy"] + [_pct(_get(m, "decision", "acc")) for m in ms],
            ["Earliness"] + [_num(m.get("earliness")) for m in ms],
            ["HM"] + [_num(m.get("hm")) for m in ms],
            ["AUC accuracy vs earliness"] + [_num(_get(m, "decision_curve", "auc")) for m in ms],
            ["ECE (per frame)"] + [_num(m.get("ece")) for m in ms],
            ["Decision rule"] + [rule_text(_get(m, "decision", "rule")) for m in ms],
            ["Time to reliable, median (frames)"] + [_num(_get(m, "time_to_reliable", "median"), 1) for m in ms]]
    blocks += ["## Early prediction", "", _table(["Metric"] + names, rows), ""]

    if any("force_mae" in m for m in ms):
        fingers = _union(ms, "force_mae_per_finger") or list(FINGERS)
        rows = [["MAE"] + [_num(m.get("force_mae")) for m in ms],
                ["RMSE"] + [_num(m.get("force_rmse")) for m in ms],
                ["Pearson r"] + [_num(m.get("force_r")) for m in ms]]
        rows += [[f"MAE {f}"] + [_num(_get(m, "force_mae_per_finger", f)) for m in ms] for f in fingers]
        rows += [[f"MAE {a}"] + [_num(_get(m, "force_mae_per_action", a)) for m in ms]
                 for a in _union(ms, "force_mae_per_action")]
        blocks += ["## Force estimation", "", _table(["Error"] + names, rows), ""]
    if units is not None and len(runs) > 1:
        blocks += differences(list(zip(names, units)))
    return "\n".join(blocks)
