"""``manipred annotate ROOT [--port 8000] [--host 127.0.0.1] [--no-browser]``."""
from __future__ import annotations

import webbrowser

from jsonargparse import ArgumentParser

from manipred.core.errors import ConfigError


def main(argv: list[str]) -> int:
    from manipred.apps.annotate.server import make_server
    from manipred.apps.webpage import serve as page

    p = ArgumentParser(prog="manipred annotate", exit_on_error=False,
                       description="Serve a local page to set each clip's touching frame, action and hand boxes, "
                                   "saved into ROOT/manifest.csv (and the box files).")
    p.add_argument("root", help="dataset root (with dataset.json and manifest.csv)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (saving is accepted from this machine only, whatever the address)")
    p.add_argument("--no-browser", action="store_true", help="do not open the page in a web browser")
    p.add_argument("--quality", type=int, default=90, help="JPEG quality of the cached frames")
    a = p.parse_args(argv)
    if not 1 <= a.quality <= 100:
        raise ConfigError(f"--quality {a.quality}: expected a JPEG quality in 1..100")
    srv = make_server(a.root, a.port, host=a.host, quality=a.quality)
    url = page.url_of(srv, "index.html")
    if not a.no_browser:
        webbrowser.open(url)
    clips = srv.api.store.clips()
    todo = sum(bool(c.missing()) for c in clips.values())
    page.run(srv, f"annotating {a.root} ({len(clips)} clips, {todo} still missing labels) at {url} "
                  f"(Ctrl-C to stop)", on_stop=srv.api.close)
    return 0
