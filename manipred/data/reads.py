"""What was read from a file, kept per process while the file is unchanged.

crossval's folds and a sweep's runs load the same dataset again and again in one process; validating every
box and force file and fingerprinting every video costs seconds a load on SynthMAD's 625 sequences, and a
lockstep crossval loads it 10 times (``benchmarks/one_off_timings.md``). A file is known by its path, inode, size and modification time: one that changes is
read again. A read that raises is not kept (the next load reads and fails again); a value it returns,
such as a problem message, is.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

T = TypeVar("T")
_KEPT: dict[tuple, object] = {}
MAX_KEPT = 50_000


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
