"""``manipred fit`` tunes the decision rule on the training fold only (inner folds), stores it in the checkpoint,
and ``manipred test`` / the report / the plots use it."""
from __future__ import annotations

import json

import pytest
import torch
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.data.manifest import load_dataset

from tests.conftest import make_feature_dataset


def _config(tmp, root, run, **extra) -> str:
    cfg = {"seed_everything": 0, "plots": False,
           "trainer": {"max_epochs": 2, "default_root_dir": str(run), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "cache_dir": str(tmp / "cache")},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}, **extra}
    path = tmp / f"{run.name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """One fit with the default (tuned threshold) rule, with spies on what the tuner and the inner folds get."""
    from manipred.training import inner_cv
    from manipred.decision import tuning

    tmp = tmp_path_factory.mktemp("decfit")
    root = make_feature_dataset(tmp / "feats")
    seen = {"tune": [], "inner": []}
    real_tune, real_init = tuning.tune, inner_cv.InnerData.__init__

    def spy_tune(rule, preds, cfg):
        seen["tune"].append([p.seq_id for p in preds])
        return real_tune(rule, preds, cfg)

    def spy_init(self, parent, train_items, test_items):
        seen["inner"].append(([it["meta"]["seq_id"] for it in train_items],
                              [it["meta"]["seq_id"] for it in test_items]))
        real_init(self, parent, train_items, test_items)

    mp = pytest.MonkeyPatch()
    mp.setattr(tuning, "tune", spy_tune)
    mp.setattr(inner_cv.InnerData, "__init__", spy_init)
    try:
        cfg = _config(tmp, root, tmp / "run", plots=True)  # the decision curve figure is checked
        assert main(["fit", "--config", cfg]) == 0
    finally:
        mp.undo()
    ds = load_dataset(root)
    test_ids = {r.seq_id for r in ds.records if r.subject == "s2"}  # loso, fold -1: the last subject is held out
    train_ids = {r.seq_id for r in ds.records} - test_ids
    return {"tmp": tmp, "root": root, "cfg": cfg, "run": tmp / "run", "seen": seen, "train": train_ids,
            "test": test_ids, "metrics": json.loads((tmp / "run" / "metrics.json").read_text())}


@pytest.mark.slow
def test_tuning_sees_the_training_fold_only(tuned):
    """Leakage through the whole loop: the tuner receives exactly one out-of-fold prediction per training
    sequence and none of the test fold; each inner model predicts only sequences it did not train on. Broken on
    purpose once (``inner_cv`` split ``train_items + test_items``): the first assertion failed."""
    seen = tuned["seen"]
    assert len(seen["tune"]) == 1
    ids = seen["tune"][0]
    assert sorted(ids) == sorted(tuned["train"]) and not set(ids) & tuned["test"]
    assert len(seen["inner"]) == 3
    held = []
    for train, test in seen["inner"]:
        assert not set(train) & set(test) and not (set(train) | set(test)) & tuned["test"]
        held += test
    assert sorted(held) == sorted(tuned["train"])
    saved = load_predictions(tuned["run"] / "tuning_predictions.npz")
    assert sorted(p.seq_id for p in saved) == sorted(tuned["train"])


@pytest.mark.slow
def test_fit_writes_tuned_rule_curve_and_ece(tuned):
    m = tuned["metrics"]
    rule = m["decision"]["rule"]
    assert rule["name"] == "threshold" and rule["k"] >= 1 and rule["threshold"] is not None
    assert m["tuning"]["k_inner"] == 3 and m["tuning"]["n_sequences"] == len(tuned["train"])
    c = m["decision_curve"]
    assert len(c["acc"]) == len(c["values"]) == len(c["earliness"]) and 0 <= c["auc"] <= 1
    assert c["tuned_value"] == rule["threshold"] and set(c["per_object"]) == {"cup", "sponge"}
    assert 0 <= m["ece"] <= 1
    raw = torch.load(str(tuned["run"] / "model.ckpt"), map_location="cpu", weights_only=True)
    assert raw["manipred_decision"]["rule"] == rule  # plain data: loads with weights_only
    report = (tuned["run"] / "report.md").read_text()
    assert "AUC accuracy vs earliness" in report and "Decision rule: threshold (top ≥" in report
    assert (tuned["run"] / "plots" / "decision_curve.png").is_file()


@pytest.mark.slow
def test_test_command_uses_the_checkpoint_rule(tuned):
    run2 = tuned["tmp"] / "retest"
    assert main(["test", "--config", tuned["cfg"], "--ckpt_path", str(tuned["run"] / "model.ckpt"),
                 f"--trainer.default_root_dir={run2}"]) == 0
    m = json.loads((run2 / "metrics.json").read_text())
    assert m["decision"] == tuned["metrics"]["decision"] and m["hm"] == tuned["metrics"]["hm"]


@pytest.mark.slow
def test_report_overlays_decision_curves(tuned, tmp_path):
    out = tmp_path / "cmp.png"
    assert main(["report", f"a={tuned['run']}", f"b={tuned['run']}", "--plot", str(out),
                 "--out", str(tmp_path / "cmp.md")]) == 0
    assert out.is_file() and "AUC accuracy vs earliness" in (tmp_path / "cmp.md").read_text()


@pytest.mark.slow
def test_pinned_rule_trains_no_inner_models(tmp_path, monkeypatch):
    """A rule with every parameter given is not tuned: no inner fit, no tuning predictions."""
    from manipred.training import inner_cv

    calls, real = [], inner_cv.inner_folds
    monkeypatch.setattr(inner_cv, "inner_folds", lambda *a, **k: calls.append(1) or real(*a, **k))
    root = make_feature_dataset(tmp_path / "feats", subjects=2, reps=2)
    cfg = _config(tmp_path, root, tmp_path / "run", decision={"name": "stable", "k": 3, "threshold": 0.4})
    assert main(["fit", "--config", cfg]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert not calls and m["tuning"] is None and not (tmp_path / "run" / "tuning_predictions.npz").exists()
    assert m["decision"]["rule"] == {"name": "stable", "k": 3, "threshold": 0.4, "temperature": 1.0, "min_frames": 0}


@pytest.mark.slow
def test_baseline_is_tuned_through_the_same_loop(tmp_path):
    root = make_feature_dataset(tmp_path / "feats", subjects=3, reps=2)
    cfg = {"seed_everything": 0, "plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"),
                                             "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "cache_dir": str(tmp_path / "cache")},
           "model": {"class_path": "manipred.models.baselines.module.BaselineModule",
                     "init_args": {"baseline": {"name": "svm", "window": 6, "pca_components": 4}}},
           "tuning": {"k_inner": 2}}
    (tmp_path / "b.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "b.yaml")]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["tuning"]["k_inner"] == 2 and m["decision"]["rule"]["name"] == "threshold"


def test_misspelled_rule_fails_before_training(tmp_path, capsys):
    rc = main(["fit", "--config", _config(tmp_path, tmp_path / "nowhere", tmp_path / "run"),
               "--decision", "{name: treshold}"])
    assert rc == 2 and "did you mean 'threshold'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
