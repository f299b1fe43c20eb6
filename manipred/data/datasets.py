"""Registered dataset sources: each returns a validated ``manifest.Dataset``."""
from __future__ import annotations

from manipred.data.manifest import Dataset, load_dataset
from manipred.core.registry import register


@register("dataset", "manifest")
def manifest_dataset(root: str) -> Dataset:
    """A dataset root on disk in the manipred layout (dataset.json + manifest.csv; videos or .npy features)."""
    return load_dataset(root)

