"""Determinism that survives the cache: the same config and seed give identical results whether the feature
cache is cold or warm, whatever ``num_workers`` extraction uses, and whichever crossval folds ran before.

The quickstart itself (cold, warm, README figures) is checked in tests/test_quickstart.py; here a tiny
rendered set (camshift + HOG, so extraction really runs) and a TCN encoder (dropout: training draws random
numbers every step) keep each run to a few seconds.
"""
import json

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.data import synth

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synth.generate("tiny", tmp_path_factory.mktemp("synth") / "tiny", progress=False)


def write_cfg(tmp_path, root, cache, run="run", workers=0):
    c = {"seed_everything": 3,
         "plots": False, "trainer": {"max_epochs": 3, "default_root_dir": str(tmp_path / run), "accelerator": "cpu"},
         "data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": "camshift",
                  "backbone": {"name": "hog", "input_size": 64}, "cache_dir": str(cache), "batch_size": 4,
                  "num_workers": workers},
         "model": {"class_path": "manipred.models.module.ManipulationModule",
                   "init_args": {"encoder": {"name": "tcn", "hidden": 8, "proj": 8, "levels": 2, "dropout": 0.3}}}}
    p = tmp_path / f"{run}.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def same_predictions(a, b):
    pa, pb = load_predictions(a), load_predictions(b)
    assert [p.seq_id for p in pa] == [p.seq_id for p in pb]
    for x, y in zip(pa, pb):
        np.testing.assert_array_equal(x.probs, y.probs)


def test_cold_warm_and_workers_give_identical_metrics(tiny, tmp_path):
    """Broken once by removing the extraction DataLoader's own generator in features/cache.py and the dedicated
    seed in ManipulationModule.build: the cold run's metrics differed from the warm run's (the DataLoader drew
    its base seed from the global RNG only when it extracted)."""
    runs = [("cold", tmp_path / "c1", 0), ("warm", tmp_path / "c1", 0), ("workers", tmp_path / "c2", 2)]
    for run, cache, workers in runs:
        assert main(["fit", "--config", str(write_cfg(tmp_path, tiny, cache, run, workers))]) == 0
    assert len(list((tmp_path / "c1").glob("*/*.npy"))) == 30 and len(list((tmp_path / "c2").glob("*/*.npy"))) == 30
    texts = [(tmp_path / run / "metrics.json").read_text() for run, _, _ in runs]
    assert texts[0] == texts[1] == texts[2]
    same_predictions(tmp_path / "cold" / "predictions.npz", tmp_path / "warm" / "predictions.npz")


def test_crossval_fold_alone_equals_the_same_fold_inside_crossval(tiny, tmp_path):
    """Inside crossval, s02 runs after s01 extracted every sequence and trained (same process); alone, s02
    extracts itself. Broken once as above (no dedicated generators): fold s02's metrics differed."""
    cfg = write_cfg(tmp_path, tiny, tmp_path / "ca")
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "cv"), "--folds", "[s01, s02]"]) == 0
    alone = write_cfg(tmp_path, tiny, tmp_path / "cb", run="alone")
    assert main(["crossval", "--config", str(alone), "--out", str(tmp_path / "cv1"), "--folds", "[s02]"]) == 0
    inside, single = tmp_path / "cv" / "folds" / "subject_s02", tmp_path / "cv1" / "folds" / "subject_s02"
    assert json.loads((inside / "metrics.json").read_text()) == json.loads((single / "metrics.json").read_text())
    same_predictions(inside / "predictions.npz", single / "predictions.npz")
