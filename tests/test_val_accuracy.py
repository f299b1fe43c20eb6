"""``val/acc_frame`` is the frame accuracy pooled over every valid frame of the evaluated fold (torchmetrics
``MulticlassAccuracy``, micro, padded frames ignored): exactly what the per-frame predictions give, whatever
the batch size and however unequal the clip lengths."""
from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from manipred.features.datamodule import SequenceDataModule, collate
from manipred.models.module import ManipulationModule
from tests.conftest import make_feature_dataset


@pytest.mark.parametrize("batch_size", [1, 4, 7])
def test_val_acc_frame_is_the_pooled_frame_accuracy(tmp_path, batch_size):
    """Broken once by going back to the batch-weighted mean of per-batch frame accuracies (the ``self.log`` of
    ``ok.float().mean()`` with ``batch_size=bs``): all three cases failed (batch_size=1: 0.333 logged against
    0.325 pooled, every clip weighed alike whatever its length of 20-35 frames; 4 and 7 the same way per batch)."""
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=3)
    dm = SequenceDataModule(dataset={"name": "manifest", "root": str(root)}, batch_size=batch_size, fold="s1")
    dm.setup("validate")
    torch.manual_seed(0)
    module = ManipulationModule(encoder={"name": "lstm", "hidden": 8, "proj": 8})
    module.build(dm.dims)
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                        enable_checkpointing=False)
    got = trainer.validate(module, datamodule=dm, verbose=False)[0]["val/acc_frame"]
    with torch.inference_mode():
        preds = module.predict_batch(collate(dm.test_items))
    ok = np.concatenate([p.probs.argmax(1) == p.target for p in preds])
    lengths = {len(p.probs) for p in preds}
    assert len(lengths) > 1  # unequal clips: a mean over batches or clips would differ from the pooled one
    assert got == pytest.approx(ok.mean(), abs=1e-6)


@pytest.mark.slow
def test_val_acc_frame_under_ddp_counts_every_frame_once(tmp_path):
    """``manipred validate`` under DDP (2 CPU processes, gloo) on a held-out fold of 17 sequences gives the
    frame accuracy of the run's own per-frame predictions: the metric is synchronised over the ranks and the
    validation sampler gives each sequence to one rank only. Broken once by leaving Lightning's sampler in
    place (``each_once`` ignored): it repeats one sequence to even out the two shares, and DDP logged 0.331
    against the pooled 0.300."""
    import csv
    import json
    import os
    import subprocess
    import sys

    import yaml

    from manipred.apps.cli import main
    from manipred.core.contract import load_predictions
    from manipred.data.manifest import write_dataset

    root = make_feature_dataset(tmp_path / "d", subjects=3, reps=3)
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    rows = [r for r in rows if r["seq_id"] != next(r["seq_id"] for r in rows if r["subject"] == "s2")]
    write_dataset(root, json.loads((root / "dataset.json").read_text()), rows)
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "fit"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    preds = load_predictions(tmp_path / "fit" / "predictions.npz")
    assert len(preds) == 17
    pooled = np.concatenate([p.probs.argmax(1) == p.target for p in preds]).mean()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MANIPRED_WANDB": "0"}
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "validate", "--config", str(tmp_path / "cfg.yaml"),
                          "--ckpt_path", str(tmp_path / "fit" / "model.ckpt"), "--trainer.strategy", "ddp",
                          "--trainer.devices", "2", "--trainer.default_root_dir", str(tmp_path / "ddp")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    logged = [r for f in (tmp_path / "ddp").rglob("metrics.csv") for r in csv.DictReader(open(f))
              if r.get("val/acc_frame")]
    assert len(logged) == 1
    assert float(logged[0]["val/acc_frame"]) == pytest.approx(pooled, abs=1e-6)
