"""Crossval folds as separate jobs (a scheduler's array, one `crossval --data.fold i` each) into one folder, then
`crossval` on that folder aggregates the finished folds without training them again."""
from __future__ import annotations

import json

import pytest

from manipred.apps.cli import main
from tests.conftest import make_feature_dataset
from tests.test_cli import _cfg


@pytest.mark.slow
def test_folds_run_as_jobs_then_aggregate_without_retraining(tmp_path, capsys):
    """Broken on purpose once: run_crossval ignoring fold.done -> the aggregating run trained both folds again
    (their metrics.json rewritten) and this failed."""
    cfg = _cfg(tmp_path, make_feature_dataset(tmp_path / "d", subjects=2, reps=1))
    out = tmp_path / "cv"
    for i in (0, 1):  # what `--array=0-1` runs, one job each (the README recipe)
        assert main(["crossval", "--config", str(cfg), "--out", str(out), "--data.fold", str(i)]) == 0
    folds = sorted(p.name for p in (out / "folds").iterdir())
    assert len(folds) == 2 and all((out / "folds" / f / "fold.done").is_file() for f in folds)
    stamps = {f: (out / "folds" / f / "metrics.json").stat().st_mtime_ns for f in folds}
    capsys.readouterr()
    assert main(["crossval", "--config", str(cfg), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("done before, skipped") == 2 and "fit + test" not in printed, printed
    assert stamps == {f: (out / "folds" / f / "metrics.json").stat().st_mtime_ns for f in folds}
    agg = json.loads((out / "metrics.json").read_text())
    assert len(agg["folds"]) == 2
    per = [json.loads((out / "folds" / f / "metrics.json").read_text())["acc_frame"] for f in folds]
    assert agg["acc_frame"] == pytest.approx(sum(per) / 2)
