"""Per-sequence parts of the headline metrics, their bootstrap CIs, the crossval hook and the seeds summary."""
from __future__ import annotations

import json

import numpy as np
import pytest

from manipred.core.contract import SequencePrediction
from manipred.core.errors import DataError
from manipred.evaluation import aggregate, evaluate
from manipred.evaluation.metrics import EvalConfig
from manipred.evaluation.stats import ci95, crossval_ci95, seed_summary
from manipred.evaluation.units import HEADLINE, UnitScores, load_run_units, reduce, run_value, settings_of, unit_scores
from manipred.evaluation.results import write_results

CLASSES = ["cup/drink", "cup/pound", "cup/shake", "sponge/squeeze", "sponge/wash", "sponge/wipe"]
RULE = {"rule": {"name": "threshold", "k": 2, "threshold": 0.6}, "tuning": None}


def make_preds(seed: int = 0, subjects=("s0", "s1", "s2"), n: int = 12, strength: float = 2.0,
               odd: bool = True) -> list[SequencePrediction]:
    """Predictions with the cases the evaluator treats specially: masked frames, an unlabelled sequence, an
    empty one, NaN force frames, a sequence without true forces."""
    rng = np.random.default_rng(seed)
    out = []
    for s in subjects:
        for i in range(n):
            c = i % len(CLASSES)
            T = int(rng.integers(12, 30))
            logits = rng.normal(size=(T, len(CLASSES)))
            logits[:, c] += np.linspace(-1, strength, T)
            p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
            mask = rng.random(T) > 0.15
            ft = rng.random((T, 4))
            f = np.clip(ft + rng.normal(0, 0.1, ft.shape), 0, 1)
            if odd and i == 1:
                ft[2, 1] = np.nan  # a true-force frame with a NaN value: dropped from the MAE
            target = -1 if odd and i == 2 else c
            if odd and i == 3:
                mask[:] = False
            out.append(SequencePrediction(f"{s}_{i}", p, target, CLASSES, touch_frame=int(rng.integers(0, T)),
                                          mask=mask, forces=f, forces_true=None if odd and i == 4 else ft,
                                          meta={"subject": s, "object": CLASSES[c].split("/")[0]}))
    return out


def test_parts_reproduce_write_results_exactly(tmp_path):
    preds = make_preds()
    m = write_results(preds, tmp_path, decision=RULE, plots=False)
    units = {("", 0): unit_scores(preds, *settings_of(m))}
    for k in ("acc_frame", "acc_video", "hm", "earliness", "auc_observed"):
        assert run_value(units, k) == m[k], k  # bit for bit
    assert run_value(units, "force_mae") == pytest.approx(m["force_mae"], rel=1e-12)  # torch sums in its order
    saved = load_run_units(tmp_path)  # predictions.npz holds float32: the same up to that rounding
    assert list(saved) == [("", 0)]
    for k in HEADLINE:
        assert run_value(saved, k) == pytest.approx(m[k], rel=1e-6), k
    assert m["ci95_method"] == f"bootstrap over the {m['n_sequences_labelled']} sequences, 2000 replicates"
    assert set(m["ci95"]) == set(HEADLINE)
    for k, (lo, hi) in m["ci95"].items():
        assert lo < m[k] < hi, k
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["ci95"] == m["ci95"]
    md = (tmp_path / "report.md").read_text()
    lo, hi = m["ci95"]["acc_frame"]
    assert f"| Frame accuracy | {100 * m['acc_frame']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] |" in md
    assert "95 % confidence interval (bootstrap over the" in md
    assert write_results(preds, tmp_path / "again", decision=RULE, plots=False)["ci95"] == m["ci95"]  # fixed seed


def test_report_without_ci_looks_as_before():
    from manipred.evaluation.report import render_report

    m = evaluate(make_preds())
    md = render_report(m, "run")
    assert "confidence interval" not in md and f"| Frame accuracy | {100 * m['acc_frame']:.1f}% |" in md


def _unit(x: list[float]) -> UnitScores:
    u = UnitScores()
    u.ids["acc_video"] = np.array([f"q{i}" for i in range(len(x))], dtype=object)
    u.parts["acc_video"] = (np.asarray(x, float),)
    return u


def test_bootstrap_one_unit_matches_numpy():
    x = np.array([1, 0, 1, 1, 0, 1, 1, 1.0])
    got = ci95({("", 0): _unit(list(x))}, replicates=1000, seed=7)
    idx = np.random.default_rng(7).integers(0, len(x), size=(1000, len(x)))
    reps = np.array([x[row].mean() for row in idx])
    assert got["ci95"]["acc_video"] == list(np.percentile(reps, [2.5, 97.5]))
    assert got["ci95_method"] == "bootstrap over the 8 sequences, 1000 replicates"


def test_bootstrap_three_units_matches_numpy():
    """Two stages: draw 3 units with replacement, then each drawn unit's sequences; mean over the drawn units."""
    xs = [np.array([1, 0, 1.0]), np.array([0, 0, 1, 0.0]), np.array([1, 1.0])]
    got = ci95({(f"f{i}", 0): _unit(list(x)) for i, x in enumerate(xs)}, replicates=500, seed=3)
    rng = np.random.default_rng(3)
    picks = rng.integers(0, 3, size=(500, 3))
    slot_value = {}
    for u, x in enumerate(xs):
        slots = list(zip(*np.nonzero(picks == u)))
        rows = rng.integers(0, len(x), size=(len(slots), len(x)))
        for (b, j), r in zip(slots, rows):
            slot_value[b, j] = x[r].mean()
    reps = [np.mean([slot_value[b, j] for j in range(3)]) for b in range(500)]
    lo, hi = got["ci95"]["acc_video"]
    assert [lo, hi] == pytest.approx(list(np.percentile(reps, [2.5, 97.5])), abs=1e-15)
    assert got["ci95_method"] == "bootstrap over 3 (fold, seed) units and their sequences, 500 replicates"


def test_crossval_ci95_scores_each_fold_with_its_rule():
    preds = make_preds(subjects=("s0", "s1", "s2"))
    rules = {"s0": {"name": "threshold", "k": 1, "threshold": 0.3}, "s1": {"name": "threshold", "k": 2, "threshold": 0.35},
             "s2": {"name": "stable", "k": 2, "threshold": 0.25}}
    from manipred.decision import build

    per_fold = {f"subject={s}": evaluate([p for p in preds if p.meta["subject"] == s], EvalConfig(), build(r))
                for s, r in rules.items()}
    agg = aggregate(list(per_fold.values()))
    agg["folds"] = {f: {} for f in per_fold}  # as crossval records them
    out = crossval_ci95(agg, preds, per_fold)
    assert out["ci95_method"].startswith("bootstrap over 3 (fold, seed) units")
    units = {(f, 0): unit_scores([p for p in preds if f"subject={p.meta['subject']}" == f], *settings_of(m))
             for f, m in per_fold.items()}
    for k in ("acc_frame", "acc_video", "hm", "earliness", "auc_observed"):
        assert run_value(units, k) == agg[k], k
        assert out["ci95"][k][0] <= agg[k] <= out["ci95"][k][1], k
    # without the fold rules (all scored with the aggregate's, here the stable default) hm differs
    assert crossval_ci95(agg, preds)["ci95"]["hm"] != out["ci95"]["hm"]
    kfold = {"kfold=0": per_fold["subject=s0"], "kfold=1": per_fold["subject=s1"]}
    with pytest.raises(DataError, match="has no meta 'fold'"):
        crossval_ci95(agg, preds, kfold)
    tagged = [SequencePrediction(p.seq_id, p.probs, p.target, p.class_names, p.touch_frame, p.mask, p.forces,
                                 p.forces_true, {**p.meta, "fold": "kfold=0", "seed": 1}) for p in preds]
    assert crossval_ci95(agg, tagged, kfold)["ci95_method"].startswith("bootstrap over the")


def test_load_run_units_of_a_crossval_layout(tmp_path):
    preds = make_preds()
    for s in ("s0", "s1"):
        d = tmp_path / "folds" / f"subject_{s}"
        write_results([p for p in preds if p.meta["subject"] == s], d, decision=RULE, plots=False)
        (d / "fold.done").write_text(json.dumps({"fold": f"subject={s}", "seconds": 1.0}))
    units = load_run_units(tmp_path)
    assert sorted(units) == [("subject=s0", 0), ("subject=s1", 0)]
    assert units[("subject=s0", 0)].n("acc_frame") == 10  # 12 minus the unlabelled and the empty sequence
    folds = [json.loads((d / "metrics.json").read_text()) for d in sorted((tmp_path / "folds").iterdir())]
    assert all("ci95" in m for m in folds)
    agg = aggregate(folds)  # the folds' intervals are not an interval of their mean
    assert "ci95" not in agg and "ci95_method" not in agg and "ci95" not in agg["std"]
    assert load_run_units(tmp_path / "nowhere") is None


def test_load_run_units_of_a_crossval_with_seeds_scores_each_seed_with_its_own_rule(tmp_path):
    """crossval --seeds: folds/F/seeds/seed_K/ each with its own tuned rule; the fold and run levels hold means,
    whose averaged rule (k = 2.5) is no rule. Broken once each: units read from the run level (the layout has no
    fold-level predictions) -> "decision 'threshold' argument 'k': expected int or None, got 2.5"; every unit
    scored with seed 0's rule -> seed 1's hm differs."""
    preds = make_preds()
    rules = {0: RULE, 1: {"rule": {"name": "threshold", "k": 3, "threshold": 0.7}, "tuning": None}}
    for s in ("s0", "s1"):
        for seed, rule in rules.items():
            d = tmp_path / "folds" / f"subject_{s}" / "seeds" / f"seed_{seed}"
            mine = [SequencePrediction(**{**p.__dict__, "meta": {**p.meta, "fold": f"subject={s}", "seed": seed}})
                    for p in preds if p.meta["subject"] == s]
            write_results(mine, d, decision=rule, plots=False)
            (d / "fold.done").write_text(json.dumps({"fold": f"subject={s}", "seconds": 1.0}))
    top = json.loads((tmp_path / "folds" / "subject_s0" / "seeds" / "seed_0" / "metrics.json").read_text())
    top["decision"]["rule"] = {"name": "threshold", "k": 2.5, "threshold": 0.65}  # as the mean over units
    (tmp_path / "metrics.json").write_text(json.dumps(top))
    write_results(preds, tmp_path / "whole", plots=False)
    (tmp_path / "predictions.npz").write_bytes((tmp_path / "whole" / "predictions.npz").read_bytes())
    units = load_run_units(tmp_path)
    assert sorted(units) == [(f"subject={s}", k) for s in ("s0", "s1") for k in (0, 1)]
    for (fold, seed), u in units.items():  # each unit scored as its own run was, with its own rule
        own = json.loads((tmp_path / "folds" / fold.replace("=", "_") / "seeds" / f"seed_{seed}" / "metrics.json").read_text())
        for m in ("hm", "earliness"):
            assert float(reduce(m, u.parts[m])) == pytest.approx(own[m]), (fold, seed, m)


def test_seed_summary_means_over_folds_then_seeds():
    um = {("a", 0): {"acc_video": 0.2, "hm": 0.5}, ("b", 0): {"acc_video": 0.4, "hm": None},
          ("a", 1): {"acc_video": 0.6, "hm": 0.1}, ("b", 1): {"acc_video": 1.0, "hm": 0.3},
          ("a", 2): {"acc_video": 0.5, "hm": 0.2}, ("b", 2): {"acc_video": 0.7, "hm": 0.4}}
    s = seed_summary(um)
    assert s["n_seeds"] == 3 and list(s["per_seed"]) == ["0", "1", "2"]
    assert s["per_seed"]["0"] == {"acc_video": pytest.approx(0.3), "hm": 0.5}
    assert s["per_seed"]["1"] == {"acc_video": pytest.approx(0.8), "hm": pytest.approx(0.2)}
    assert s["acc_video"] == pytest.approx((0.3 + 0.8 + 0.6) / 3) and s["hm"] == pytest.approx((0.5 + 0.2 + 0.3) / 3)
    assert "force_mae" not in s
    with pytest.raises(DataError, match="no \\(fold, seed\\) metrics"):
        seed_summary({})


def test_report_of_a_crossval_with_seeds_shows_std_and_ci():
    from manipred.evaluation.report import render_report

    preds = make_preds()
    folds = [evaluate([p for p in preds if p.meta["subject"] == s]) for s in ("s0", "s1", "s2")]
    agg = aggregate(folds)
    agg.update(crossval_ci95({**agg, "folds": {f"subject=s{i}": {} for i in range(3)}}, preds), n_seeds=3)
    md = render_report(agg, "cv")
    lo, hi = agg["ci95"]["hm"]
    assert f"| HM(acc, 1 − earliness) | {agg['hm']:.3f} ± {agg['std']['hm']:.3f} [{lo:.3f}, {hi:.3f}] |" in md
    assert "Headline values: the mean over 3 seeds." in md and "bootstrap over 3 (fold, seed) units" in md
