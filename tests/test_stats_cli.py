"""The intervals and paired comparisons on a real (tiny) crossval: every fold's metrics.json has its ci95, the
crossval hook and ``manipred report`` read all folds' predictions."""
from __future__ import annotations

import json

import pytest

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.evaluation.stats import crossval_ci95
from manipred.evaluation.units import HEADLINE, load_run_units, run_value
from tests.conftest import make_feature_dataset
from tests.test_cli import _cfg


@pytest.mark.slow
def test_crossval_intervals_and_report(tmp_path, capsys):
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=2)
    out = tmp_path / "cv"
    assert main(["crossval", "--config", str(_cfg(tmp_path, root)), "--out", str(out)]) == 0
    agg = json.loads((out / "metrics.json").read_text())
    per_fold = {}
    for d in sorted((out / "folds").iterdir()):
        m = json.loads((d / "metrics.json").read_text())
        assert m["ci95_method"] == f"bootstrap over the {m['n_sequences_labelled']} sequences, 2000 replicates"
        assert m["ci95"]["acc_frame"][0] <= m["acc_frame"] <= m["ci95"]["acc_frame"][1]
        per_fold[json.loads((d / "fold.done").read_text())["fold"]] = m
    ci = crossval_ci95(agg, load_predictions(out / "predictions.npz"), per_fold)
    assert ci["ci95_method"] == "bootstrap over 2 (fold, seed) units and their sequences, 2000 replicates"
    assert set(ci["ci95"]) == {k for k in HEADLINE if agg.get(k) is not None} >= {"acc_frame", "hm"}
    units = load_run_units(out)
    assert sorted(units) == [("subject=s0", 0), ("subject=s1", 0)]
    for k in ci["ci95"]:
        assert run_value(units, k) == pytest.approx(agg[k], rel=1e-6), k  # predictions.npz holds float32
    capsys.readouterr()
    assert main(["report", f"A={out}", f"B={out}"]) == 0
    text = capsys.readouterr().out
    assert "Paired over the 2 (fold, seed) unit(s) and 24 sequences both runs have" in text
    assert text.count("no difference detectable at this size") == len(ci["ci95"])  # a run against itself
