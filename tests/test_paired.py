"""Paired differences between runs (``manipred.evaluation.paired``) against hand-computed values, and the
Differences block of ``manipred report``."""
from __future__ import annotations

import numpy as np
import pytest

from manipred.apps.cli import main
from manipred.decision import build
from manipred.evaluation import evaluate
from manipred.evaluation.paired import compare, permutation_p, shared, verdict
from manipred.evaluation.report import compare_runs
from manipred.evaluation.units import UnitScores, unit_scores
from manipred.evaluation.results import write_results
from tests.test_stats import RULE, make_preds


def units_of(values: dict[tuple[str, int], list[float]], metric: str = "acc_video", prefix: str = "q"
             ) -> dict[tuple[str, int], UnitScores]:
    out = {}
    for key, x in values.items():
        u = UnitScores()
        u.ids[metric] = np.array([f"{key[0]}-{prefix}{i}" for i in range(len(x))], dtype=object)
        u.parts[metric] = (np.asarray(x, float),)
        out[key] = u
    return out


def test_permutation_p_three_units_by_hand():
    """Units of one sequence each, A = (0, 0, 1), B = (1, 1, 1): Δ = (1 + 1 + 0) / 3 = 2/3. Swapping a pair flips
    its difference; the third is 0 either way. Of the 8 patterns, |Δ*| = 2/3 when the first two swap alike
    (4 patterns), else 0: p = 4/8."""
    a = units_of({("f0", 0): [0], ("f1", 0): [0], ("f2", 0): [1]})
    b = units_of({("f0", 0): [1], ("f1", 0): [1], ("f2", 0): [1]})
    r = compare(a, b)["acc_video"]
    assert r["delta"] == pytest.approx(2 / 3) and r["n_units"] == 3 and r["n_sequences"] == 3
    assert r["p"] == 0.5 and r["p_method"] == "exact over all 8 swap patterns"
    assert verdict("A", "B", r) == "no difference detectable at this size"


def test_permutation_p_one_unit_by_hand():
    """A = (0, 0, 0, 1), B = (1, 1, 1, 1): differences (1, 1, 1, 0), Δ = 3/4; |Δ*| = 3/4 only when the first three
    swap alike: 2 x 2 (the fourth either way) of 16 patterns, p = 0.25."""
    a = units_of({("", 0): [0, 0, 0, 1]})
    b = units_of({("", 0): [1, 1, 1, 1]})
    r = compare(a, b)["acc_video"]
    assert r["delta"] == 0.75 and r["p"] == 0.25


def test_paired_bootstrap_matches_numpy():
    xa, xb = np.array([0, 1, 0, 1, 1, 0, 0, 1.0]), np.array([1, 1, 0, 1, 1, 1, 0, 1.0])
    r = compare(units_of({("", 0): list(xa)}), units_of({("", 0): list(xb)}), replicates=1000, seed=5)["acc_video"]
    idx = np.random.default_rng(5).integers(0, 8, size=(1000, 8))
    reps = np.array([xb[i].mean() - xa[i].mean() for i in idx])
    assert r["ci95"] == list(np.percentile(reps, [2.5, 97.5]))


def test_large_difference_is_found_and_no_difference_is_not():
    rng = np.random.default_rng(0)
    a = {(f"f{u}", s): list((rng.random(20) < 0.3).astype(float)) for u in range(3) for s in range(2)}
    b = {k: [1.0] * 20 for k in a}
    r = compare(units_of(a), units_of(b))["acc_video"]
    assert r["p_method"] == "5000 random swap patterns" and r["p"] < 0.001 and r["ci95"][0] > 0.5
    assert verdict("A", "B", r) == "B > A"
    assert verdict("B", "A", compare(units_of(b), units_of(a))["acc_video"]) == "A < B"
    same = compare(units_of(a), units_of(a))["acc_video"]
    assert same["delta"] == 0 and same["p"] == 1.0 and same["ci95"] == [0.0, 0.0]
    assert verdict("A", "A", same) == "no difference detectable at this size"


def test_pairs_only_shared_units_and_sequences():
    """Δ of hm (not a mean of per-sequence values) on the shared sequences equals the evaluator's values there."""
    preds = make_preds()
    other = make_preds(seed=1, strength=3.0)
    a_preds = [p for p in preds if p.meta["subject"] != "s2"]  # A lacks s2; B lacks s0_5
    b_preds = [p for p in other if p.seq_id != "s0_5"]
    rule = build({"name": "threshold", "k": 2, "threshold": 0.4})
    ua, ub = {("", 0): unit_scores(a_preds, rule=rule)}, {("", 0): unit_scores(b_preds, rule=rule)}
    common = {p.seq_id for p in a_preds} & {p.seq_id for p in b_preds}
    r = compare(ua, ub)
    ma = evaluate([p for p in a_preds if p.seq_id in common], rule=rule)
    mb = evaluate([p for p in b_preds if p.seq_id in common], rule=rule)
    assert ma["hm"] > 0 and mb["hm"] > 0
    for k in ("hm", "acc_frame", "auc_observed", "force_mae"):
        assert r[k]["delta"] == pytest.approx(mb[k] - ma[k], abs=1e-12), k
    assert r["acc_frame"]["n_sequences"] == len([s for s in common if not s.endswith(("_2", "_3"))])
    assert shared(ua, {("other", 0): ub[("", 0)]}, "hm") == []  # different unit: nothing shared
    assert compare(ua, {("", 1): ub[("", 0)]}) == {}  # different seed


def test_permutation_p_counts_every_pattern():
    """Differences (1, 0, 1): |Δ*| = 2/3 when the first and third swap alike, 2 x 2 of 8 patterns; every pattern
    reaches |Δ*| >= 0."""
    a = units_of({("", 0): [0, 1, 0]})
    b = units_of({("", 0): [1, 1, 1]})
    pairs = shared(a, b, "acc_video")
    assert permutation_p("acc_video", pairs, 2 / 3) == (0.5, "exact over all 8 swap patterns")
    assert permutation_p("acc_video", pairs, 0.0)[0] == 1.0


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    write_results(make_preds(strength=0.5), root / "weak", decision=RULE, plots=False)
    write_results(make_preds(strength=4.0), root / "strong", decision=RULE, plots=False)
    write_results(make_preds(subjects=("x9",)), root / "elsewhere", decision=RULE, plots=False)
    return root


def test_report_command_prints_differences(two_runs, tmp_path, capsys):
    out = tmp_path / "cmp.md"
    assert main(["report", f"A={two_runs / 'weak'}", f"B={two_runs / 'strong'}", f"C={two_runs / 'elsewhere'}",
                 "--out", str(out)]) == 0
    text = out.read_text()
    assert "## Differences" in capsys.readouterr().out
    assert "## Differences" in text and "### B − A" in text
    assert "| Metric | A | B | Δ | 95 % CI of Δ | p | Verdict |" in text
    row = next(line for line in text.splitlines() if line.startswith("| Frame accuracy |") and "pts" in line)
    assert row.endswith("| B > A |"), row
    assert "Paired over the 1 (fold, seed) unit(s) and 30 sequences both runs have" in text
    assert "### C − A\n\nNo paired comparison: A and C share no (fold, seed) unit with common sequences" in text


def test_compare_runs_without_predictions_says_so(two_runs):
    import json

    m = json.loads((two_runs / "weak" / "metrics.json").read_text())
    text = compare_runs([("A", m), ("B", m)], [None, {}])
    assert "No paired comparison: A has no predictions.npz." in text
    assert "## Differences" not in compare_runs([("A", m), ("B", m)])  # no units given: as before


def test_report_names_a_broken_predictions_file(two_runs, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(two_runs / "weak", bad)
    (bad / "predictions.npz").write_bytes(b"not a zip")
    assert main(["report", str(two_runs / "weak"), str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad / 'predictions.npz'}: not a manipred predictions file" in err[0]
    assert main(["report", str(two_runs / "weak"), str(two_runs / "strong")]) == 0  # plain RUN: named by folder
    assert "### strong − weak" in capsys.readouterr().out


def test_a_difference_needs_both_a_small_p_and_a_ci_without_zero():
    """p < 0.05 with a CI across 0 (the permutation test per sequence, the bootstrap also over units) is no
    verdict, and neither is a CI without 0 at p >= 0.05. Broken once by deciding on p alone: failed."""
    row = {"delta": -0.029, "p": 0.0136, "ci95": [-0.058, 0.002]}
    assert verdict("SVM", "HMM", row) == "no difference detectable at this size"
    assert verdict("SVM", "HMM", {**row, "ci95": [-0.058, -0.001]}) == "HMM < SVM"
    assert verdict("SVM", "HMM", {**row, "p": 0.2, "ci95": [-0.058, -0.001]}) == "no difference detectable at this size"
