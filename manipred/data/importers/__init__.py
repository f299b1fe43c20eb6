"""``manipred import videos|features|ts``: bring your own recordings into the dataset layout
(``manipred.data.manifest``) without writing a manifest by hand. Each importer builds the dataset in a temp
folder, validates it with the normal loader and renames it into place (``importers.common``)."""
from __future__ import annotations

import importlib

from manipred.core.errors import ConfigError

KINDS = {"videos": "manipred.data.importers.videos", "features": "manipred.data.importers.features",
         "ts": "manipred.data.importers.ts"}
USAGE = """usage: manipred import <videos|features|ts> [options]

  videos DIR --out ROOT (--pattern "{subject}_{object}_{action}_{rep}.mp4" | --labels labels.csv)
         [--copy] [--boxes DIR --box-format xyxy|xywh|cxcywh [--box-normalised]] [--skip-bad] [--force]
                         a folder of clips: probe each (frames, fps), write dataset.json + manifest.csv
  features DIR --labels labels.csv --out ROOT [--variable NAME] [--field NAME] [--skip-bad] [--force]
                         precomputed T x D features in .npy, .npz or .mat (v5 and v7.3) files
  ts TRAIN.ts TEST.ts --out ROOT [--object NAME] [--subject NAME] [--fps F] [--force]
                         a UCR/UEA .ts pair as a features-only dataset (split: predefined)

Each writes the dataset into a temp folder, checks it with the loader and renames it into place.
"""


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    kind, rest = argv[0], argv[1:]
    if kind not in KINDS:
        raise ConfigError(f"manipred import: unknown kind {kind!r} (expected {', '.join(KINDS)})")
    return importlib.import_module(KINDS[kind]).main(rest)
