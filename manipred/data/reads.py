"""Reading files: their text with one-line errors, and what was read, kept per process while the file (path,
inode, size, mtime) is unchanged: crossval folds and sweep runs load the same dataset again and again, and
validating every box and force file costs seconds a load. A read that raises is not kept (the next load fails
again); a value it returns, such as a problem, is.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from manipred.core.errors import DataError

T = TypeVar("T")
_KEPT: dict[tuple, object] = {}
MAX_KEPT = 50_000


def read_text(path: Path, missing: str | None = None, encoding: str | None = None) -> str:
    """The text of ``path`` as written (``newline=""``, for csv); ``missing`` says what a file that does not
    exist is, else it "cannot read" like any other file that cannot be read."""
    try:
        with open(path, newline="", encoding=encoding) as f:
            return f.read()
    except FileNotFoundError as e:
        raise DataError(f"{path}: {missing}" if missing else f"{path}: cannot read ({e})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read ({e})") from None


def is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def once(kind: str, path: str | Path, extra, read: Callable[[], T]) -> T:
    """``read()`` for this file (``kind``: what is read; ``extra``: what else the result depends on), computed
    once while the file is unchanged. Arrays come back as copies, so a caller cannot change what is kept."""
    try:
        st = os.stat(path)
    except OSError:
        return read()  # the reader says what is wrong
    key = (kind, os.path.abspath(path), st.st_ino, st.st_size, st.st_mtime_ns, extra)
    if key not in _KEPT:
        value = read()
        if len(_KEPT) >= MAX_KEPT:
            _KEPT.clear()
        _KEPT[key] = value
    value = _KEPT[key]
    return value.copy() if isinstance(value, np.ndarray) else value  # type: ignore[return-value]
