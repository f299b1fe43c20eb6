"""Subject leakage, checked on what the Lightning loop actually trains on and on the force scale, not only
on ``folds()``."""
import shutil

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.features.datamodule import SequenceDataModule
from manipred.data.manifest import load_dataset
from manipred.models.module import ManipulationModule
from tests.conftest import make_feature_dataset


def test_force_scale_comes_from_the_training_fold_only(tmp_path):
    """Multiplying the held-out subject's forces by 10 changes nothing the model trains on: the training
    sequences' normalised forces and the scale are the same. Broken once by taking the 'dataset' scale over
    all sequences (``scale_of(items)`` in _normalise_forces): the training forces shrank about 10×."""
    root = make_feature_dataset(tmp_path / "a", subjects=3, reps=1)
    loud = tmp_path / "b"
    shutil.copytree(root, loud)
    for rec in load_dataset(loud).records:
        if rec.subject == "s2":  # the held-out subject (fold -1)
            f = np.loadtxt(rec.forces, delimiter=",", skiprows=1)
            np.savetxt(rec.forces, f * 10, delimiter=",", header="ring,middle,pointer,thumb", comments="")
    dms = []
    for r in (root, loud):
        dm = SequenceDataModule(dataset={"name": "manifest", "root": str(r)}, fold=-1, batch_size=4)
        dm.setup("fit")
        dms.append(dm)
    a, b = dms
    assert {it["meta"]["subject"] for it in a.test_items} == {"s2"}
    assert len(a.train_items) == len(b.train_items) > 0
    for x, y in zip(a.train_items, b.train_items):
        assert x["meta"]["subject"] != "s2"
        np.testing.assert_array_equal(x["forces"], y["forces"])
    assert max(float(it["forces"].max()) for it in a.train_items) == 1.0  # scaled by the training maximum
    assert np.mean([float((it["forces"] >= 1).mean()) for it in b.test_items]) > \
        np.mean([float((it["forces"] >= 1).mean()) for it in a.test_items])  # the loud subject saturates


@pytest.mark.slow
@pytest.mark.parametrize("path", ["lightning", "lockstep"])
def test_crossval_trains_without_the_held_out_subject_and_folds_cover_the_dataset(tmp_path, monkeypatch, path):
    """A spy records every training sequence's subject, per fold, in a real crossval (3 subjects, as run by
    the CLI): on ManipulationModule.training_step for the Lightning loop (``--lockstep false``), on the
    sequences of each model handed to ``lockstep.train`` for the default path. The held-out subject never
    reaches training, each fold's predictions.npz holds exactly the held-out subject's sequences, and the
    folds' predictions together are every sequence of the dataset, once. Broken once by making setup() train
    on every sequence (``self.train_items = items``): the spy saw the held-out subject in every fold, on both
    paths."""
    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=1)
    cfg = {"plots": False, "trainer": {"max_epochs": 2, "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    seen: dict[str, set] = {}
    real = ManipulationModule.training_step

    used = set()

    def spy(self, batch, batch_idx):
        used.add("lightning")
        dm = self.trainer.datamodule  # the decision rule's inner fits train on an InnerData of the outer fold
        fold = getattr(dm, "parent", dm).fold_name
        seen.setdefault(fold, set()).update(m["subject"] for m in batch["meta"])
        return real(self, batch, batch_idx)

    from manipred.training import lockstep

    real_train = lockstep.train

    def spy_train(jobs, *a, **k):
        used.add("lockstep")
        for job in jobs:
            seen.setdefault(job.name.split(":")[0], set()).update(it["meta"]["subject"] for it in job.items)
        return real_train(jobs, *a, **k)

    monkeypatch.setattr(ManipulationModule, "training_step", spy)
    monkeypatch.setattr(lockstep, "train", spy_train)
    extra = ["--lockstep", "false"] if path == "lightning" else []
    assert main(["crossval", "--config", str(tmp_path / "cfg.yaml"), "--out", str(tmp_path / "cv"), *extra]) == 0
    assert used == {path}
    subjects = {"s0", "s1", "s2"}
    assert set(seen) == {f"subject={s}" for s in subjects}
    for s in subjects:
        assert seen[f"subject={s}"] == subjects - {s}, (s, seen)
    all_ids = []
    for s in subjects:
        preds = load_predictions(tmp_path / "cv" / "folds" / f"subject_{s}" / "predictions.npz")
        assert {p.meta["subject"] for p in preds} == {s}
        want = sorted(r.seq_id for r in load_dataset(root).records if r.subject == s)
        assert sorted(p.seq_id for p in preds) == want
        all_ids += want
    assert sorted(all_ids) == sorted(r.seq_id for r in load_dataset(root).records)
    assert sorted(p.seq_id for p in load_predictions(tmp_path / "cv" / "predictions.npz")) == sorted(all_ids)
