"""Serve a study folder on 127.0.0.1, read-only: the participant downloads the responses file from the page
and hands it back."""
from __future__ import annotations

from pathlib import Path

from manipred.core.errors import DataError
from manipred.apps.webpage import serve as page


def make_server(folder: str | Path, port: int = 8000, quiet: bool = False):
    """A read-only server for ``folder`` bound to 127.0.0.1 only (``port=0``: any free port; see ``server_port``)."""
    folder = Path(folder)
    if not (folder / "index.html").is_file() or not (folder / "study.json").is_file():
        raise DataError(f"{folder}: not a study folder (needs index.html and study.json; "
                        f"make one with 'manipred humanstudy make')")
    return page.make_server(folder, port, host="127.0.0.1", quiet=quiet)
