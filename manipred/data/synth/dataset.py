"""The registered ``synth`` dataset: generated once into its root, then read like any dataset on disk."""
from __future__ import annotations

from pathlib import Path

from manipred.data.manifest import Dataset, load_dataset
from manipred.core.registry import register
from manipred.data.synth.generate import generate


@register("dataset", "synth")
def synth_dataset(preset: str = "quickstart", root: str | None = None, seed: int = 0,
                  overrides: dict | None = None) -> Dataset:
    """Procedural SynthMAD/SynthHAF, generated once into ``root`` (default data/synth-<preset>-s<seed>) and reused."""
    root_path = Path(root or f"data/synth-{preset}-s{seed}")
    if not (root_path / "manifest.csv").is_file():
        generate(preset, root_path, seed=seed, **(overrides or {}))
    return load_dataset(root_path)
