"""``val/acc_frame`` is the frame accuracy pooled over every valid frame of the evaluated fold (torchmetrics
``MulticlassAccuracy``, micro, padded frames ignored): exactly what the per-frame predictions give, whatever
the batch size and however unequal the clip lengths."""
from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from manipred.data.datamodule import SequenceDataModule, collate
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
