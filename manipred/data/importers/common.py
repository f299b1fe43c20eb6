"""What every importer shares: the dataset built in a temp folder beside ``--out``, validated with the normal
loader and only then renamed into place (never half-written), the labels CSV, the refused-input report."""
from __future__ import annotations

import csv
import io
import os
import re
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from jsonargparse import ArgumentParser

from manipred.data.manifest import Problems, load_dataset, write_dataset
from manipred.core.errors import DataError
from manipred.data.reads import read_text

_NAME = re.compile(r"[^A-Za-z0-9_.-]+")


def parser(kind: str, description: str, inputs: str = "") -> ArgumentParser:
    """The parser of ``manipred import <kind>``, with the options every importer has; an importer of a folder
    of ``inputs`` can skip the bad ones and name the dataset."""
    p = ArgumentParser(prog=f"manipred import {kind}", description=description, exit_on_error=False)
    p.add_argument("--out", required=True, help="dataset root to write")
    p.add_argument("--force", action="store_true", help="replace an existing dataset at --out")
    if inputs:
        p.add_argument("--skip-bad", action="store_true", help=f"import the good {inputs} even if some are refused")
        p.add_argument("--name", default=None, help="dataset name (default: the folder's name)")
    return p


def safe_name(text: str) -> str:
    """A label or id usable as a file name: runs of other characters become '-'."""
    return _NAME.sub("-", str(text).strip()).strip("-") or "x"


def read_labels(labels: Path) -> tuple[list[str], list[dict]]:
    """A labels CSV: its header and its rows, names and cells stripped ("" where a row is short)."""
    reader = csv.DictReader(io.StringIO(read_text(labels, "labels file does not exist"), newline=""))
    header = [h.strip() for h in reader.fieldnames or []]
    return header, [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]


@contextmanager
def staged(out: str | Path, force: bool) -> Iterator[Path]:
    """Yield a temp folder beside ``out``; on success it replaces ``out`` (only then is the old one
    removed), on any error it is deleted and ``out`` is left as it was. A non-empty ``out`` needs ``force``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: exists and is not a folder (choose another --out)")
    if out.is_dir() and any(out.iterdir()) and not force:
        held = (out / "manifest.csv").exists() or (out / "dataset.json").exists()
        raise DataError(f"{out}: {'already holds a dataset' if held else 'exists and is not empty'} (pass --force "
                        f"to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old.", suffix=".tmp"))
            os.replace(out, old / "d")
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def finish(tmp: Path, info: dict, rows: list[dict], out: str | Path | None = None) -> None:
    """Write dataset.json + manifest.csv into the staged folder and check them with the normal loader, so
    an import never produces a dataset that ``validate`` would refuse. Data an action classifier cannot use
    (an object with one action) is imported, with a warning: a force-only model can use it."""
    if not rows:
        raise DataError("nothing to import: no input was usable (see the lines above)")
    write_dataset(tmp, info, rows)
    problems = Problems()
    ds = load_dataset(tmp, problems=problems)
    if problems.items:
        raise DataError(f"internal: the imported dataset does not validate: {problems.items[0]}")
    ds.root = Path(out) if out is not None else ds.root  # the message names the dataset's final place
    problem = ds.unclassifiable()
    if problem is not None:
        print(f"warning: {problem}", file=sys.stderr)


def refuse_or_report(bad: list[tuple[str, str]], kinds: dict[str, str], n_good: int, skip_bad: bool) -> str:
    """Every refused input (kind, line) gets one line naming it. Without ``skip_bad`` any refusal stops the
    import (nothing written): a single one is the error line itself, several are printed and counted in the
    error line. With ``skip_bad`` they are printed and the import goes on. Returns the counts as text."""
    counts = {k: sum(1 for kind, _ in bad if kind == k) for k in kinds}
    summary = ", ".join(f"{n} {kinds[k]}" for k, n in counts.items() if n)
    if len(bad) == 1 and not skip_bad:
        raise DataError(f"{bad[0][1]} (nothing written; --skip-bad imports the other {n_good})")
    for _, line in bad:
        print(line, file=sys.stderr)
    if bad and not skip_bad:
        raise DataError(f"{len(bad)} inputs refused ({summary}); nothing written; --skip-bad imports the "
                        f"other {n_good}")
    return summary


def declared_actions(rows: list[dict]) -> dict[str, list[str]]:
    """objects -> actions found in ``rows``, sorted (stable whatever the file order)."""
    return {o: sorted({r["action"] for r in rows if r["object"] == o}) for o in sorted({r["object"] for r in rows})}
