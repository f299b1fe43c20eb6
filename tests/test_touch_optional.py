"""``touch_frame`` is optional: empty (or no column) means unknown; touch-aligned metrics cover only the
sequences that have one and say how many; metrics over the fraction observed cover all."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from manipred.core.contract import SequencePrediction
from manipred.data.manifest import UNKNOWN_TOUCH, load_dataset, write_dataset
from manipred.core.errors import DataError
from manipred.evaluation import aggregate, evaluate, render_report
from manipred.evaluation.plots import plot_all

CLASSES = ["cup/drink", "cup/pound", "cup/shake"]


def _rewrite(root, fn):
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    fn(rows)
    write_dataset(root, json.loads((root / "dataset.json").read_text()), rows)


def test_empty_touch_frame_is_unknown(feature_dataset):
    """Broken on purpose: parsing an empty touch_frame with ``int`` again (as before) fails this test
    with "'' is not an integer"."""
    _rewrite(feature_dataset, lambda rows: rows[0].update(touch_frame=""))
    ds = load_dataset(feature_dataset)
    assert ds.records[0].touch_frame == UNKNOWN_TOUCH and not ds.records[0].has_touch
    assert all(r.has_touch for r in ds.records[1:])


def test_touch_frame_column_may_be_absent(feature_dataset):
    _rewrite(feature_dataset, lambda rows: [r.pop("touch_frame") for r in rows])
    assert "touch_frame" not in open(feature_dataset / "manifest.csv").readline()
    ds = load_dataset(feature_dataset)
    assert {r.touch_frame for r in ds.records} == {UNKNOWN_TOUCH}


@pytest.mark.parametrize("value,expect", [("-1", "touch_frame: -1 outside"), ("x", "'x' is not an integer")])
def test_a_given_touch_frame_is_still_checked(feature_dataset, value, expect):
    _rewrite(feature_dataset, lambda rows: rows[0].update(touch_frame=value))
    with pytest.raises(DataError, match=expect):
        load_dataset(feature_dataset)


def _preds(touches):
    rng = np.random.default_rng(0)
    out = []
    for i, t in enumerate(touches):
        p = rng.dirichlet(np.ones(3), size=20)
        out.append(SequencePrediction(f"s{i}", p, i % 3, CLASSES, touch_frame=t,
                                      meta={"object": "cup", "subject": "a"}))
    return out


def test_metrics_count_known_touch_frames_and_report_says_so(tmp_path):
    """Broken on purpose: counting ``n_sequences_touch_known`` over all sequences regardless of touch
    (``len(seqs_all)``) makes the report say "known for 3 of 3" and fails this test."""
    m = evaluate(_preds([5, -1, -1]))
    assert m["n_sequences_touch_known"] == 1
    assert m["acc_curve"]["n_sequences"] == 1 and m["acc_at_touch"]["n_excluded_no_touch"] == 2
    assert m["time_to_reliable"]["n_excluded_no_touch"] == 2
    assert set(m["acc_observed_curve"]["count"]) == {3}  # every sequence at every fraction observed
    md = render_report(m, "run")
    assert "touch frame known for 1 of 3 sequences" in md
    assert "metrics over the fraction observed cover all" in md


def test_no_touch_frame_at_all_still_gives_every_other_metric(tmp_path):
    """All touch frames unknown: touch-aligned parts are empty (not an error), observed-fraction metrics
    are computed over every sequence, the report and plots are written."""
    preds = _preds([-1, -1])
    m = evaluate(preds)
    json.dumps(m, allow_nan=False)
    assert m["n_sequences_touch_known"] == 0
    assert m["acc_curve"]["n_sequences"] == 0 and m["acc_at_touch"]["n"] == {"-10": 0, "0": 0, "10": 0, "25": 0}
    assert m["auc_observed"] is not None and m["earliness"] is not None and m["hm"] is not None
    md = render_report(m, "run")
    assert "touch frame known for 0 of 2 sequences" in md
    plot_all(preds, m, tmp_path)
    assert (tmp_path / "acc_curves.png").is_file()
    ag = aggregate([m, evaluate(_preds([3, -1]))])
    assert ag["totals"]["n_sequences_touch_known"] == 1
    assert "touch frame known for 1 of 4 sequences" in render_report(ag, "mean")
