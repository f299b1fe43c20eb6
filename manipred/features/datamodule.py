"""``SequenceDataModule``: dataset -> (cached) feature sequences -> one fold's padded batches with masks."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from torch.nn.utils.rnn import pad_sequence

from manipred.core import registry
from manipred.core.contract import FINGERS, Dims, split_class
from manipred.data import splits
from manipred.data.splits import Scheme
from manipred.features.cache import CropArgs, CropConfig, extract
from manipred.core.registry import BackboneSpec, DatasetSpec, TrackerSpec
from manipred.data.manifest import Dataset, read_forces
from manipred.core.errors import ConfigError, DataError


class EpochShuffle(torch.utils.data.Sampler):
    """A shuffled order that depends only on (seed, epoch): Lightning calls ``set_epoch`` before each epoch,
    so a resumed fit replays epoch k's order exactly, and nothing else that drew random numbers before
    (feature extraction, other folds, other models) changes it."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed, self.epoch = n, int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


def collate(items: list[dict]) -> dict[str, Any]:
    """Pad to the longest sequence; ``mask`` marks valid frames (padding sits after each sequence's end)."""
    with warnings.catch_warnings():  # a read-only memory map is only read here: no copy needed first
        warnings.simplefilter("ignore", UserWarning)
        feats = pad_sequence([torch.from_numpy(np.asarray(it["features"], dtype=np.float32)) for it in items], True)
    forces = pad_sequence([torch.from_numpy(it["forces"].astype(np.float32)) for it in items], batch_first=True)
    lengths = torch.tensor([len(it["features"]) for it in items])
    return {"features": feats, "mask": torch.arange(feats.shape[1]) < lengths[:, None], "lengths": lengths,
            "target": torch.tensor([it["target"] for it in items]),
            "class_mask": torch.stack([torch.from_numpy(it["class_mask"]) for it in items]),
            "forces": forces, "has_forces": torch.tensor([it["has_forces"] for it in items]),
            "meta": [it["meta"] for it in items]}


class SequenceDataModule(L.LightningDataModule):
    """Feature sequences of one fold, batched with padding and masks.

    Args:
        dataset: a registered dataset (``synth``, ``manifest``) as name or ``{name: ..., **args}``.
        tracker / backbone: registered names or specs; used only when the manifest has no ``features``.
        crop: patch geometry around the tracked hand (see ``CropConfig``).
        split: 'loso' (the paper), 'predefined' (manifest split column), 'kfold' (``k`` folds of whole
            subjects, stratified by class as far as they allow) or 'kfold_sequences' (``k`` folds of
            sequences, stratified by class; a subject can be in both train and test).
        fold: which fold of ``split`` to train/test (index, or a subject name for loso); default the last.
        label_space: 'object' restricts each sequence to its object's actions (the paper's 5-way per
            object, one model for all objects), 'all' classifies among every class.
        objects: keep only these objects (e.g. [cup] for one per-object model).
        force_norm: forces are divided by a scale and clipped to [0,1]: 'dataset' (max per finger over the
            training sequences), 'subject' (per subject and finger) or 'sequence' (per sequence and finger).
        batch_size: sequences per batch (the paper: 10).
        force_model: removed; V+F is ``model.init_args.force_stage`` (the force network is part of the model).
        monitor_test_fold: also log loss/accuracy on the held-out fold after every training epoch (for
            watching curves only; nothing is selected on it). ``manipred validate --config`` always does it.
    """

    def __init__(self, dataset: DatasetSpec = "synth", tracker: TrackerSpec = "camshift", backbone: BackboneSpec = "hog",
                 crop: CropArgs | None = None, split: Scheme = "loso", fold: int | str = -1, k: int = 5,
                 label_space: Literal["object", "all"] = "object", objects: list[str] | None = None,
                 force_norm: Literal["dataset", "subject", "sequence"] = "dataset",
                 batch_size: int = 10, num_workers: int = 0, cache_dir: str = ".cache/manipred",
                 cache_dtype: Literal["float32", "float16"] = "float32", seed: int = 0, force_model: dict | None = None,
                 monitor_test_fold: bool = False) -> None:
        super().__init__()
        self.save_hyperparameters()  # the checkpoint keeps tracker/backbone/crop, for the streaming predictor
        if label_space not in ("object", "all"):
            raise ConfigError(f"data.label_space {label_space!r}: expected 'object' or 'all'")
        if force_norm not in ("dataset", "subject", "sequence"):
            raise ConfigError(f"data.force_norm {force_norm!r}: expected 'dataset', 'subject' or 'sequence'")
        if batch_size < 1:
            raise ConfigError(f"data.batch_size {batch_size}: expected >= 1")
        for kind, spec in (("dataset", dataset), ("tracker", tracker), ("backbone", backbone)):
            registry.split_spec(kind, spec)  # unknown names fail now, with suggestions
        self.dataset_spec, self.tracker_spec, self.backbone_spec = dataset, tracker, backbone
        self.crop = CropConfig(**(crop or {}))
        self.split, self.fold, self.k, self.seed = split, fold, k, seed
        self.label_space, self.objects, self.force_norm = label_space, objects, force_norm
        self.batch_size, self.num_workers = batch_size, num_workers
        self.cache_dir, self.cache_dtype = cache_dir, cache_dtype
        if force_model is not None:
            raise ConfigError("data.force_model has moved: V+F is now model.init_args.force_stage: "
                              "{config: FORCE_CFG, ckpt: CKPT} (the same keys, under the model)")
        self.monitor_test_fold = monitor_test_fold
        self.ds: Dataset | None = None
        self.dims: Dims | None = None
        self.feature_paths: dict[str, Path] = {}
        self.train_items: list[dict] = []
        self.test_items: list[dict] = []
        self.fold_name = ""

    def load(self) -> Dataset:
        if self.ds is None:
            ds = registry.build("dataset", self.dataset_spec, where="data.dataset")
            if self.objects:
                unknown = [o for o in self.objects if o not in ds.info["actions"]]
                if unknown:
                    raise ConfigError(f"data.objects {unknown} not in the dataset's objects ({', '.join(ds.objects)})")
                ds.info = {**ds.info, "actions": {o: ds.info["actions"][o] for o in self.objects}}
                ds.records = [r for r in ds.records if r.object in self.objects]
            if not ds.records:
                raise DataError(f"{ds.root}: no sequences left after selecting objects {self.objects}")
            self.ds = ds
        return self.ds

    def check_classifiable(self) -> None:
        """One line (DataError) if the data cannot train or score an action classifier (an object with fewer
        than 2 actions)."""
        problem = self.load().unclassifiable(self.label_space)
        if problem is not None:
            raise DataError(problem)

    def prepare_data(self) -> None:
        ds = self.load()
        self.extracted = extract(ds, self.tracker_spec, self.backbone_spec, self.crop, self.cache_dir,
                                 self.cache_dtype, self.num_workers)
        self.feature_paths = self.extracted.paths

    def all_folds(self) -> list[splits.Fold]:
        return splits.folds(self.load().records, self.split, self.k, self.seed)

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        """Move a batch's tensors only: ``meta`` (a list of dicts per sequence) is not walked every step."""
        if not isinstance(batch, dict):
            return super().transfer_batch_to_device(batch, device, dataloader_idx)
        return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}

    def setup(self, stage: str | None = None) -> None:
        if self.dims is not None:
            return
        if not self.feature_paths:
            self.prepare_data()
        ds = self.load()
        fold = splits.select_fold(self.all_folds(), self.fold)
        self.fold_name = fold.name
        names = ds.class_names
        finfo = ds.force_info
        fingers = list(finfo.get("fingers") or FINGERS)
        items, dim = [], None
        for rec in ds.records:
            feats = np.load(self.feature_paths[rec.seq_id], mmap_mode="r")
            if feats.ndim != 2 or feats.shape[0] != rec.n_frames:
                raise DataError(f"{self.feature_paths[rec.seq_id]}: shape {feats.shape}, expected "
                                f"(n_frames={rec.n_frames}, D)")
            if dim is None:
                dim = feats.shape[1]
            elif feats.shape[1] != dim:
                raise DataError(f"{self.feature_paths[rec.seq_id]}: feature dimension {feats.shape[1]}, "
                                f"other sequences have {dim}")
            forces = read_forces(rec, ds.info) if rec.forces is not None else None
            class_mask = np.array([split_class(n)[0] == rec.object for n in names]) \
                if self.label_space == "object" else np.ones(len(names), bool)
            items.append({"features": feats, "raw_forces": forces, "target": names.index(rec.label),
                          "class_mask": class_mask, "has_forces": forces is not None,
                          "meta": {"seq_id": rec.seq_id, "subject": rec.subject, "object": rec.object,
                                   "action": rec.action, "touch_frame": rec.touch_frame}})
        self._normalise_forces(items, fold.train, len(fingers))
        self.train_items = [items[i] for i in fold.train]
        self.test_items = [items[i] for i in fold.test]
        if not self.train_items or not self.test_items:
            raise DataError(f"fold {fold.name}: empty {'training' if not self.train_items else 'test'} set")
        self.dims = Dims(int(dim), names, len(fingers), fingers)

    def _normalise_forces(self, items: list[dict], train_idx, m: int) -> None:
        """Scale newtons to [0,1] as the paper; scales come from training sequences only ('dataset')."""
        def scale_of(group):
            vals = [it["raw_forces"] for it in group if it["raw_forces"] is not None]
            return np.max(np.concatenate(vals), axis=0) if vals else np.ones(m)

        if self.force_norm == "dataset":
            s = scale_of([items[i] for i in train_idx])
            scales = [s] * len(items)
        elif self.force_norm == "subject":
            subject = [it["meta"]["subject"] for it in items]
            per = {s: scale_of([it for it, s2 in zip(items, subject) if s2 == s]) for s in set(subject)}
            scales = [per[s] for s in subject]
        else:
            scales = [scale_of([it]) for it in items]
        for it, s in zip(items, scales):
            f = it.pop("raw_forces")
            T = it["features"].shape[0]
            it["forces"] = np.clip(f / np.maximum(s, 1e-9), 0, 1) if f is not None else np.zeros((T, m))

    def _loader(self, items: list[dict], shuffle: bool, each_once: bool = False) -> torch.utils.data.DataLoader:
        # A generator of its own even without shuffling: a DataLoader without one draws its base seed from
        # the global RNG, so the model's training randomness would depend on how many loaders ran before.
        g = torch.Generator().manual_seed(self.seed)
        sampler = EpochShuffle(len(items), self.seed) if shuffle else None
        if each_once and torch.distributed.is_available() and torch.distributed.is_initialized() \
                and torch.distributed.get_world_size() > 1:
            # DDP: every sequence on exactly one rank (Lightning's sampler repeats a few to even out the shares),
            # so the metrics synchronised over the ranks (val/acc_frame) count each frame once
            from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler

            sampler = UnrepeatedDistributedSampler(items, shuffle=False)
        return torch.utils.data.DataLoader(items, batch_size=self.batch_size, sampler=sampler,
                                           collate_fn=collate, generator=g)

    def train_dataloader(self):
        return self._loader(self.train_items, shuffle=True)

    def val_dataloader(self):
        # `manipred validate --config` scores the held-out fold; during fit it is not touched unless asked
        # (monitor_test_fold), and it is never used to select a model.
        if self.trainer is not None and self.trainer.state.fn == "fit" and not self.monitor_test_fold:
            return []
        return self._loader(self.test_items, shuffle=False, each_once=True)

    def test_dataloader(self):
        return self._loader(self.test_items, shuffle=False)

    predict_dataloader = test_dataloader

    def sequences(self, which: str = "train") -> list[dict]:
        return self.train_items if which == "train" else self.test_items
