"""Atomic file writes: nothing is ever left half-written (temp file in the same folder, then rename)."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from manipred.core.errors import ConfigError

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path beside ``path``; on success it is renamed onto ``path``, on error removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix + ".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give the final file the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_jsonable) + "\n")


def save_npy(path: str | Path, array: np.ndarray) -> None:
    with atomic_path(path, suffix=".npy") as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array)


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_checkpoint(path: str | Path) -> dict:
    """A manipred checkpoint's contents (``torch.load`` on CPU), or a one-line ``ConfigError`` naming the file:
    missing, unreadable (corrupt, truncated, not a torch file) or not from ``manipred fit``."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: checkpoint does not exist")
    try:
        raw = torch.load(str(path), map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - whatever torch/pickle say, the file is not a usable checkpoint
        why = (str(e).strip().splitlines() or [""])[0]
        raise ConfigError(f"{path}: cannot be read as a checkpoint ({type(e).__name__}: {why})") from None
    if not isinstance(raw, dict) or "manipred_dims" not in raw:
        raise ConfigError(f"{path}: not a manipred model checkpoint (no manipred_dims)")
    return raw


def safe_filename(text: str, keep: str = "-_.") -> str:
    """``text`` usable as a file name: every character other than a letter, a digit or one of ``keep`` becomes
    ``_`` (one for one, so distinct ids of the same length stay distinct)."""
    return "".join(c if c.isalnum() or c in keep else "_" for c in text)


def read_yaml(path: str | Path) -> Any:
    """A YAML file's content; an unreadable file or invalid YAML fails in one line naming the file."""
    import yaml

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
