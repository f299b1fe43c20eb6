"""The one pipeline (manipred.training.pipeline): a fold model's result depends on its config, data and seed only.

The same fold model, trained by ``fit`` alone (with its inner tuning models), inside a crossval with the tuned
rule (every fold's final and inner models in one lockstep plan) and inside a crossval with a fixed rule (the
final models only), gives identical test predictions, bit for bit. Broken once: the heads on a strided view of
the stacked encoder output (``stacked_forward`` without ``.contiguous()``): the three runs differed.
"""
import json

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from tests.conftest import make_feature_dataset

FIXED = "{name: stable, k: 5, threshold: 0.5}"


def _cfg(tmp_path, root):
    c = {"seed_everything": 3, "plots": False,
         "trainer": {"max_epochs": 3, "default_root_dir": str(tmp_path / "fit"), "accelerator": "cpu"},
         "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4,
                  "cache_dir": str(tmp_path / "cache"), "fold": "s1"},
         "model": {"class_path": "manipred.models.module.ManipulationModule",
                   "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 6},
                                 "heads": {"action": "action", "force": {"name": "force", "weight": 0.5}}}}}
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(c))
    return str(p)


def _probs(run):
    return {p.seq_id: p.probs for p in load_predictions(run / "predictions.npz")}


@pytest.mark.slow
def test_a_fold_model_does_not_depend_on_what_is_trained_beside_it(tmp_path, capsys):
    cfg = _cfg(tmp_path, make_feature_dataset(tmp_path / "d", subjects=3))
    assert main(["fit", "--config", cfg]) == 0
    assert "training: 4 models in lockstep" in capsys.readouterr().out  # the final model and 3 inner models
    assert main(["crossval", "--config", cfg, "--out", str(tmp_path / "tuned")]) == 0
    assert "training: 12 models in lockstep" in capsys.readouterr().out
    assert main(["crossval", "--config", cfg, "--out", str(tmp_path / "fixed"), "--decision", FIXED]) == 0
    assert "training: 3 models in lockstep" in capsys.readouterr().out
    fit = _probs(tmp_path / "fit")
    for run in ("tuned", "fixed"):
        fold = _probs(tmp_path / run / "folds" / "subject_s1")
        assert fold.keys() == fit.keys()
        assert all(np.array_equal(fold[k], fit[k]) for k in fit), run
    a, b = (json.loads((tmp_path / r / "metrics.json").read_text())["folds"] for r in ("tuned", "fixed"))
    assert {k: v["acc_frame"] for k, v in a.items()} == {k: v["acc_frame"] for k, v in b.items()}


@pytest.mark.slow
def test_seeds_are_more_models_of_the_plan(tmp_path, capsys):
    """--seeds 2: one plan of both seeds' models; metrics.json gets n_seeds, per_seed (each seed's mean equal
    to a one-seed run with that seed) and ci95; a bad count is one line."""
    cfg = _cfg(tmp_path, make_feature_dataset(tmp_path / "d", subjects=2))
    assert main(["crossval", "--config", cfg, "--out", str(tmp_path / "two"), "--seeds", "2", "--decision", FIXED]) == 0
    assert "training: 4 models in lockstep (2 folds × 2 seeds: final models)" in capsys.readouterr().out
    m = json.loads((tmp_path / "two" / "metrics.json").read_text())
    assert m["n_seeds"] == 2 and set(m["per_seed"]) == {"3", "4"}
    assert m["acc_video"] == pytest.approx(np.mean([v["acc_video"] for v in m["per_seed"].values()]))
    assert set(m["ci95"]) >= {"acc_frame", "acc_video"} and "(fold, seed) units" in m["ci95_method"]
    assert main(["crossval", "--config", cfg, "--out", str(tmp_path / "one"), "--seed_everything", "4",
                 "--decision", FIXED]) == 0
    one = json.loads((tmp_path / "one" / "metrics.json").read_text())
    assert one["acc_video"] == pytest.approx(m["per_seed"]["4"]["acc_video"])
    assert main(["crossval", "--config", cfg, "--out", str(tmp_path / "bad"), "--seeds", "0"]) == 2
    assert "seeds: 0: expected a whole number >= 1" in capsys.readouterr().err


def test_a_plan_holds_no_copy_of_the_features(tmp_path):
    """A fold's untrained and inner models are copies of its model; a plain deep copy also copied the CLI's
    optimizer factory, whose parsed config holds the data module, so every model read all memory-mapped
    features into memory (8 GB for a SynthMAD crossval). Broken once: the inner models by copy.deepcopy ->
    this failed."""
    from manipred.training.pipeline import plan_fold

    fold = plan_fold(["--config", _cfg(tmp_path, make_feature_dataset(tmp_path / "d", subjects=3))], "s1",
                     tmp_path / "f")
    assert fold.inner, "the tuned rule trains inner models"
    for job, _ in fold.inner:
        assert job.module.optimizer_fn is fold.final.module.optimizer_fn  # shared, never copied
        assert job.module.net is not fold.final.module.net
