"""Feature cache: tracker + crop + backbone run once per sequence, stored as T×D ``.npy`` under a content key.

The folder key hashes the dataset's declaration, the tracker's and backbone's ``cache_key()`` and the crop; each
file name carries a digest of the sequence's video and box file, so a change recomputes only what it affects.
Files are written atomically, so an interrupted extraction resumes at the sequence in flight.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypedDict

import numpy as np

from manipred.core import registry
from manipred.data.manifest import Dataset, SequenceRecord, read_boxes
from manipred.data.reads import once
from manipred.core.errors import DataError
from manipred.core.io import safe_filename, save_npy, write_json


@dataclass(frozen=True)
class CropConfig:
    """Patch geometry: a square of ``side`` source pixels (the paper: 224 on 640×480), or, when ``side`` is
    None, ``scale`` × the larger box side; resized to the backbone's input size."""

    side: int | None = None
    scale: float = 1.6


class CropArgs(TypedDict, total=False):
    """``CropConfig``'s fields as a config mapping (``data.crop``), so that a misspelled key fails at parse time."""

    side: int | None
    scale: float


def _file_digest(path: Path, chunk: int = 1 << 20) -> str:
    if path.is_dir():
        listing = "".join(f"{p.name}:{p.stat().st_size};" for p in sorted(path.iterdir()))
        return hashlib.sha1(listing.encode()).hexdigest()
    return once("digest", path, chunk, lambda: _digest(path, chunk))


def _digest(path: Path, chunk: int) -> str:
    h = hashlib.sha1()
    size = path.stat().st_size
    h.update(str(size).encode())
    with open(path, "rb") as f:
        h.update(f.read(chunk))
        if size > 2 * chunk:
            f.seek(-chunk, os.SEEK_END)
            h.update(f.read(chunk))
    return h.hexdigest()


def dataset_fingerprint(ds: Dataset) -> str:
    """The dataset's declaration (dataset.json + manifest.csv). Each sequence's own files are fingerprinted in
    its file name (``sequence_file``), so any subset of the dataset fills the same cache folder."""
    h = hashlib.sha1()
    for name in ("dataset.json", "manifest.csv"):
        h.update((ds.root / name).read_bytes())
    return h.hexdigest()


def sequence_file(folder: Path, rec: SequenceRecord) -> Path:
    h = hashlib.sha1(_file_digest(rec.video).encode())
    if rec.boxes is not None:
        h.update(_file_digest(rec.boxes).encode())
    return folder / f"{safe_filename(rec.seq_id)}-{h.hexdigest()[:10]}.npy"


class _PatchSequences:
    """Map-style dataset: sequence i -> (i, patches T×S×S×3 uint8, hand visible T bool), in workers."""

    def __init__(self, records: list[SequenceRecord], tracker_spec, crop: CropConfig, size: int) -> None:
        self.records, self.tracker_spec, self.crop, self.size = records, tracker_spec, crop, size
        self._tracker = None

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int):
        from manipred.data.video import iter_frames
        from manipred.features.tracking.crop import crop_patch, crop_side

        rec = self.records[i]
        if self._tracker is None:
            self._tracker = registry.build("tracker", self.tracker_spec, where="data.tracker")
        tracker = self._tracker
        tracker.reset()
        hints = read_boxes(rec) if rec.boxes is not None else None
        patches, visible = [], []
        t = -1
        for t, frame in enumerate(iter_frames(rec.video, fps=rec.fps)):
            if t >= rec.n_frames:
                break
            box = tracker.step(frame, None if hints is None else hints[t])
            side = crop_side(box, self.crop.side, self.crop.scale, frame_shape=frame.shape)
            patches.append(crop_patch(frame, box, side, self.size))
            visible.append(bool(getattr(tracker, "hand_visible", True)))
        if t + 1 < rec.n_frames:
            raise DataError(f"{rec.video}: truncated at frame {t + 1} of {rec.n_frames} (manifest row {rec.row})")
        return i, np.stack(patches), np.asarray(visible, dtype=bool)


@dataclass
class Extracted:
    """Where each sequence's features are, and what this call had to compute."""

    folder: Path
    paths: dict[str, Path]
    computed: int = 0      # sequences whose features were computed now
    forwards: int = 0      # patches through the backbone now (0 for a warm cache)

    def frames_without_hand(self) -> dict[str, tuple[int, int] | None]:
        """Per sequence (frames where the tracker reported no hand, frames), from the flags saved with each
        feature file (``hand_file``); None where there are none (precomputed features, older caches)."""
        flags = {sid: np.load(hand_file(p)) if hand_file(p).is_file() else None for sid, p in self.paths.items()}
        return {sid: None if v is None else (int((~v).sum()), int(v.size)) for sid, v in flags.items()}


def hand_file(features: Path) -> Path:
    """The tracker's per-frame hand-visible flags (T bool) of a cached feature file."""
    return features.parent / "hand_visible" / features.name


@dataclass
class Plan:
    """What an extraction has to do: the cache folder, every sequence's file, the sequences still missing."""

    folder: Path
    paths: dict[str, Path]
    todo: list[SequenceRecord]
    backbone: object = None
    precomputed: bool = False


def plan(ds: Dataset, tracker_spec, backbone_spec, crop: CropConfig = CropConfig(),
         cache_dir: str | Path = ".cache/manipred", dtype: str = "float32", clean: bool = True) -> Plan:
    """The cache folder (created, with key.json) and the sequences whose features are missing; ``clean``
    removes the temp files a killed run left (never while another process may be writing them)."""
    if all(r.features is not None for r in ds.records):
        return Plan(ds.root, {r.seq_id: r.features for r in ds.records}, [], precomputed=True)
    missing_video = [r for r in ds.records if r.video is None and r.features is None]
    if missing_video:
        r = missing_video[0]
        raise DataError(f"{ds.root / 'manifest.csv'} row {r.row}: no video and no features for {r.seq_id!r}")
    if dtype not in ("float32", "float16"):
        raise DataError(f"feature cache dtype {dtype!r}: expected float32 or float16")
    tracker = registry.build("tracker", tracker_spec, where="data.tracker")
    backbone = registry.build("backbone", backbone_spec, where="data.backbone")
    fields = {"tracker": tracker.cache_key(), "backbone": backbone.cache_key(), "crop": asdict(crop), "dtype": dtype}
    key = json.dumps({"dataset": dataset_fingerprint(ds), **fields}, sort_keys=True, default=str)
    folder = Path(cache_dir) / hashlib.sha1(key.encode()).hexdigest()[:16]
    paths = {r.seq_id: (r.features or sequence_file(folder, r)) for r in ds.records}
    todo = [r for r in ds.records if r.features is None and not paths[r.seq_id].is_file()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / "key.json", {"dataset": str(ds.root), **fields})
    except OSError as e:
        raise DataError(f"{folder}: cannot write the feature cache ({e.strerror})") from None
    if clean:
        for stale in [*folder.glob(".*.tmp"), *folder.glob("hand_visible/.*.tmp")]:
            stale.unlink(missing_ok=True)
    return Plan(folder, paths, todo, backbone)


def patch_loader(todo: list[SequenceRecord], tracker_spec, crop: CropConfig, size: int, num_workers: int = 0):
    import torch

    return torch.utils.data.DataLoader(
        _PatchSequences(todo, tracker_spec, crop, size), batch_size=None, shuffle=False,
        num_workers=num_workers, persistent_workers=False,
        generator=torch.Generator().manual_seed(0))  # its own: iterating must not draw from the global RNG


def write_sequence(backbone, rec: SequenceRecord, path: Path, patches, visible, dtype: str) -> int:
    """The backbone over one sequence's patches, saved atomically (hand flags first, features last: a features
    file means the sequence is complete). Returns the patches forwarded."""
    feats = np.asarray(backbone(np.asarray(patches)), dtype=np.float32)
    if not np.isfinite(feats).all():
        raise DataError(f"backbone {backbone.name!r} produced NaN/inf features for {rec.seq_id!r}")
    try:
        save_npy(hand_file(path), np.asarray(visible, dtype=bool))
        save_npy(path, feats.astype(dtype))
    except OSError as e:
        raise DataError(f"{path}: cannot write features ({e.strerror})") from None
    return len(patches)


def extract(ds: Dataset, tracker_spec, backbone_spec, crop: CropConfig = CropConfig(),
            cache_dir: str | Path = ".cache/manipred", dtype: str = "float32", num_workers: int = 0,
            progress: bool | None = None) -> Extracted:
    """Features for every sequence of ``ds`` (from the manifest's own ``features`` column when present)."""
    pl = plan(ds, tracker_spec, backbone_spec, crop, cache_dir, dtype)
    result = Extracted(pl.folder, pl.paths)
    if not pl.todo:
        return result
    backbone, todo = pl.backbone, pl.todo
    loader = patch_loader(todo, tracker_spec, crop, backbone.input_size, num_workers)
    from tqdm import tqdm

    show = sys.stderr.isatty() if progress is None else progress
    for i, patches, visible in tqdm(loader, total=len(todo), desc=f"extract {backbone.name}", disable=not show,
                                    unit="seq"):
        rec = todo[int(i)]
        result.forwards += write_sequence(backbone, rec, pl.paths[rec.seq_id], patches, visible, dtype)
        result.computed += 1
    return result
