"""The local page server of the human study and the annotation page: ``http.server`` serving one folder, on
127.0.0.1 by default. With an ``api``, requests under ``/api/`` go to ``api.handle`` (an ``ApiError`` becomes its
status with ``{"error": message}``). Writes (POST) are accepted only from a loopback client, as JSON, from a page
of this server (``Origin``) with a ``Host`` naming this machine, so that a web page elsewhere cannot post into a
dataset, even by rebinding its name to 127.0.0.1."""
from __future__ import annotations

import functools
import http.server
import ipaddress
import json
import signal
import threading
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from manipred.core.errors import DataError

MAX_BODY = 1 << 20  # bytes per POST
LOCAL_NAMES = ("127.0.0.1", "localhost", "[::1]")


@dataclass
class Reply:
    body: bytes
    content_type: str = "application/json"
    status: int = 200
    headers: dict = field(default_factory=dict)

    @classmethod
    def json(cls, obj, status: int = 200) -> "Reply":
        return cls(json.dumps(obj).encode(), "application/json", status)


class ApiError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = int(status), " ".join(str(message).split())


def _is_loopback(addr: str) -> bool:
    try:
        return ipaddress.ip_address(addr.split("%")[0]).is_loopback
    except ValueError:
        return False


class PageHandler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map,
                      ".js": "text/javascript", ".json": "application/json", ".css": "text/css"}

    def end_headers(self) -> None:
        if not getattr(self, "_cache_set", False):
            self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, fmt: str, *args) -> None:  # quieter than the default: one line per request
        if not getattr(self.server, "quiet", False):
            super().log_message(fmt, *args)

    def log_request(self, code="-", size="-") -> None:
        if not isinstance(code, int) or code >= 400 or getattr(self.server, "log_ok", True):
            super().log_request(code, size)

    def _api_path(self) -> tuple[str, dict[str, str]] | None:
        if getattr(self.server, "api", None) is None:
            return None
        url = urllib.parse.urlsplit(self.path)
        return (url.path, dict(urllib.parse.parse_qsl(url.query))) if url.path.startswith("/api/") else None

    def do_GET(self) -> None:
        api = self._api_path()
        if api is None:
            return super().do_GET()
        self._answer("GET", *api, None)

    def do_POST(self) -> None:
        api = self._api_path()
        if api is None:
            return self._send(Reply.json({"error": "this server is read-only"}, 405))
        status, problem = self._write_problem()
        if problem:
            return self._send(Reply.json({"error": problem}, status))
        try:
            n = int(self.headers.get("Content-Length") or "")
        except ValueError:
            return self._send(Reply.json({"error": "POST needs a Content-Length"}, 411))
        if not 0 <= n <= MAX_BODY:
            return self._send(Reply.json({"error": f"POST body of {n} bytes (at most {MAX_BODY})"}, 413))
        self._answer("POST", *api, self.rfile.read(n))

    def _write_problem(self) -> tuple[int, str]:
        if not _is_loopback(self.client_address[0]):
            return 403, f"saving is only allowed from this machine (request from {self.client_address[0]})"
        host = (self.headers.get("Host") or "").lower()
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if name not in LOCAL_NAMES and name != self.server.server_address[0]:
            return 403, f"Host {host!r} is not this machine"
        origin = self.headers.get("Origin")
        if origin is not None and urllib.parse.urlsplit(origin).netloc.lower() != host:
            return 403, f"Origin {origin!r} is not this page"
        if (self.headers.get("Content-Type") or "").split(";")[0].strip().lower() != "application/json":
            return 415, "Content-Type must be application/json"
        return 200, ""

    def _answer(self, method: str, path: str, query: dict, body: bytes | None) -> None:
        try:
            reply = self.server.api.handle(method, path, query, body)
        except ApiError as e:
            reply = Reply.json({"error": e.message}, e.status)
        except Exception as e:  # noqa: BLE001 - the page shows one line; the console keeps the traceback
            self.log_error("%s %s failed: %r", method, path, e)
            reply = Reply.json({"error": f"{type(e).__name__}: {e}".splitlines()[0]}, 500)
        self._send(reply)

    def _send(self, reply: Reply) -> None:
        try:
            self.send_response(reply.status)
            self.send_header("Content-Type", reply.content_type)
            self.send_header("Content-Length", str(len(reply.body)))
            for k, v in reply.headers.items():
                self.send_header(k, v)
            self._cache_set = "Cache-Control" in reply.headers
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(reply.body)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page went away (a reload while a frame was loading)


def make_server(folder: str | Path, port: int = 8000, host: str = "127.0.0.1", quiet: bool = False,
                api=None, log_ok: bool = True) -> http.server.ThreadingHTTPServer:
    """A server for the files in ``folder`` (``port=0``: any free port; see ``server_port``). ``api``: an object
    with ``handle(method, path, query, body) -> Reply`` (None: read-only, POST refused). ``quiet``: log nothing;
    ``log_ok=False``: log only failed requests."""
    handler = functools.partial(PageHandler, directory=str(Path(folder).resolve()))
    try:
        srv = http.server.ThreadingHTTPServer((host, int(port)), handler)
    except OSError as e:
        raise DataError(f"{host}:{port}: cannot listen ({e.strerror or e}); try another --port") from None
    srv.daemon_threads = True
    srv.quiet, srv.api, srv.log_ok = quiet, api, log_ok
    return srv


def url_of(srv: http.server.HTTPServer, page: str = "") -> str:
    host = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "[::1]"}.get(srv.server_address[0], srv.server_address[0])
    return f"http://{host}:{srv.server_port}/{page}"


def run(srv: http.server.HTTPServer, message: str, on_stop: Callable[[], None] | None = None) -> None:
    """Serve until Ctrl-C (or until ``srv.shutdown()`` from another thread), then close everything.

    Ctrl-C works even when the process started with SIGINT ignored (any command started with ``&`` from a
    script inherits that, and Python then never raises ``KeyboardInterrupt``): the handler is set while serving."""
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.default_int_handler) if main else None
    print(message, flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        print("stopped", flush=True)
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
        srv.server_close()
        if on_stop is not None:
            on_stop()


def background(srv: http.server.HTTPServer) -> http.server.HTTPServer:
    """Serve from a daemon thread (tests, notebooks); stop with ``srv.shutdown(); srv.server_close()``."""
    threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    return srv
