"""Registered dataset sources: each returns a validated ``manifest.Dataset``."""
from __future__ import annotations

from pathlib import Path

from manipred.data.manifest import Dataset, load_dataset
from manipred.registry import register


@register("dataset", "manifest")
def manifest_dataset(root: str) -> Dataset:
    """A dataset root on disk in the manipred layout (dataset.json + manifest.csv; videos or .npy features)."""
    return load_dataset(root)


@register("dataset", "synth")
def synth_dataset(preset: str = "quickstart", root: str | None = None, seed: int = 0,
                  overrides: dict | None = None) -> Dataset:
    """Procedural SynthMAD/SynthHAF, generated once into ``root`` (default data/synth-<preset>-s<seed>) and reused."""
    from manipred.data import synth

    root_path = Path(root or f"data/synth-{preset}-s{seed}")
    if not (root_path / "manifest.csv").is_file():
        synth.generate(preset, root_path, seed=seed, **(overrides or {}))
    return load_dataset(root_path)
