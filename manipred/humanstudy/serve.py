"""Serve a study folder on 127.0.0.1 with the standard library's ``http.server`` (read-only, no uploads: the
participant downloads the responses file from the page and hands it back)."""
from __future__ import annotations

import functools
import http.server
import threading
from pathlib import Path

from manipred.errors import DataError


class _Handler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map,
                      ".js": "text/javascript", ".json": "application/json", ".css": "text/css"}

    def end_headers(self) -> None:
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, fmt: str, *args) -> None:  # quieter than the default: one line per request
        if not getattr(self.server, "quiet", False):
            super().log_message(fmt, *args)


def make_server(folder: str | Path, port: int = 8000, quiet: bool = False) -> http.server.ThreadingHTTPServer:
    """A server for ``folder`` bound to 127.0.0.1 only (``port=0``: any free port; see ``server_port``)."""
    folder = Path(folder)
    if not (folder / "index.html").is_file() or not (folder / "study.json").is_file():
        raise DataError(f"{folder}: not a study folder (needs index.html and study.json; "
                        f"make one with 'manipred humanstudy make')")
    handler = functools.partial(_Handler, directory=str(folder.resolve()))
    try:
        srv = http.server.ThreadingHTTPServer(("127.0.0.1", int(port)), handler)
    except OSError as e:
        raise DataError(f"127.0.0.1:{port}: cannot listen ({e.strerror}); try another --port") from None
    srv.quiet = quiet
    return srv


def serve(folder: str | Path, port: int = 8000, background: bool = False):
    """Serve until interrupted (or, with ``background``, in a daemon thread: returns the server)."""
    srv = make_server(folder, port, quiet=background)
    if background:
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        return srv
    print(f"serving {folder} at http://127.0.0.1:{srv.server_port}/ (Ctrl-C to stop)", flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.server_close()
    return srv
