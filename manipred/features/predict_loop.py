"""Feature extraction in Lightning's predict loop, on any accelerator, device and node count and strategy
(``manipred extract --trainer.devices 2 --trainer.strategy ddp``). Rank r takes every world_size-th of rank 0's
list of missing sequences and writes each exactly as :func:`manipred.features.cache.extract` does, so the files
are identical to one process's. Every rank must see the cache folder (one machine or a shared file system).
"""
from __future__ import annotations

import os
import sys

import lightning.pytorch as pl

from manipred.core import registry
from manipred.features.cache import CropConfig, Extracted, patch_loader, plan, write_sequence

TRAINER_KEYS = ("accelerator", "devices", "num_nodes", "strategy", "precision")


class _Extractor(pl.LightningModule):
    def __init__(self, records, all_records, paths, tracker_spec, backbone_spec, backbone, crop: CropConfig,
                 dtype: str, num_workers: int, progress: bool) -> None:
        super().__init__()
        self.backbone_spec = backbone_spec
        self.by_id = {r.seq_id: r for r in all_records}
        self.records, self.paths, self.tracker_spec, self.backbone = records, paths, tracker_spec, backbone
        self.crop, self.cache_dtype, self.num_workers, self.progress = crop, dtype, num_workers, progress
        self.mine: list = []
        self.bar = None

    def setup(self, stage: str) -> None:
        # every rank extracts from rank 0's list: a rank starting late must not see files written meanwhile
        ids = self.trainer.strategy.broadcast([r.seq_id for r in self.records], src=0)
        self.todo = todo = [self.by_id[i] for i in ids]
        self.mine = todo[self.trainer.global_rank::self.trainer.world_size]
        if self.trainer.world_size > 1:  # built again now that the strategy set this rank's device ("cuda")
            self.backbone = registry.build("backbone", self.backbone_spec)

    def predict_dataloader(self):
        return patch_loader(self.mine, self.tracker_spec, self.crop, self.backbone.input_size, self.num_workers)

    def transfer_batch_to_device(self, batch, device, dataloader_idx):
        return batch  # the backbone puts its input where it runs; HOG stays in numpy

    def on_predict_start(self) -> None:
        if self.trainer.is_global_zero and self.progress:
            from tqdm import tqdm

            self.bar = tqdm(total=len(self.todo), desc=f"extract {self.backbone.name} ({self.trainer.world_size} "
                            f"processes)", unit="seq")

    def _tick(self) -> None:
        if self.bar is not None:
            self.bar.n = sum(self.paths[r.seq_id].is_file() for r in self.todo)
            self.bar.refresh()

    def predict_step(self, batch, batch_idx):
        i, patches, visible = batch
        rec = self.mine[int(i)]
        write_sequence(self.backbone, rec, self.paths[rec.seq_id], patches, visible, self.cache_dtype)
        self._tick()
        return None

    def on_predict_end(self) -> None:
        self.trainer.strategy.barrier()
        self._tick()
        if self.bar is not None:
            self.bar.close()


def extract_on_trainer(ds, tracker_spec, backbone_spec, crop: CropConfig = CropConfig(),
                       cache_dir=".cache/manipred", dtype: str = "float32", num_workers: int = 0,
                       trainer: dict | None = None, progress: bool | None = None) -> Extracted | None:
    """:func:`~manipred.features.cache.extract` in ``Trainer(**trainer).predict``; None on ranks other than 0
    (they only help), the :class:`Extracted` of the whole cache on rank 0."""
    rank0 = all(os.environ.get(k, "0") == "0" for k in ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"))
    # only the launching process cleans temp files: the ranks it starts run while it may be writing
    p = plan(ds, tracker_spec, backbone_spec, crop, cache_dir, dtype, clean=rank0)
    result = Extracted(p.folder, p.paths)
    if p.precomputed or (not p.todo and rank0 and not _launched()):
        return result
    import warnings

    warnings.filterwarnings("ignore", message=".*predict returned None.*")  # on purpose: the files are the output
    opts = {k: v for k, v in (trainer or {}).items() if k in TRAINER_KEYS and v is not None}
    t = pl.Trainer(**opts, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                   enable_model_summary=False, use_distributed_sampler=False, inference_mode=True)
    module = _Extractor(p.todo, ds.records, p.paths, tracker_spec, backbone_spec, p.backbone, crop, dtype, num_workers,
                        sys.stderr.isatty() if progress is None else progress)
    t.predict(module, return_predictions=False)
    if not t.is_global_zero:
        return None
    result.computed = sum(p.paths[r.seq_id].is_file() for r in module.todo)
    result.forwards = sum(r.n_frames for r in module.todo if p.paths[r.seq_id].is_file())
    return result


def _launched() -> bool:
    """True in a rank that a launcher started (torchrun, Slurm, Lightning's own): it must join the others."""
    return any(k in os.environ for k in ("WORLD_SIZE", "LOCAL_RANK", "SLURM_NTASKS"))
