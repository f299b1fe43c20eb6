"""Headless Chromium for the page tests: the one flag set, and a small DevTools-protocol client over
``--remote-debugging-pipe`` (file descriptors 3 and 4, NUL-terminated JSON; no websocket library, no port).

``--dump-dom`` runs a page once and prints its DOM (the human-study page scripts itself with ``?autotest=1``);
``Browser`` drives a page as a user does (real key and mouse events, reloads) and reads values back.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
INSTALL_HINT = "Chromium is not installed (Debian: apt-get install -y chromium; .ci/run installs it)"


def require_chromium() -> str:
    """Chromium's path for a page test; without it the test skips saying how to install it, except under
    ``CI=true`` (as ``.ci/run`` sets it), where it fails: CI must never skip the page tests silently."""
    import pytest

    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    if os.environ.get("CI", "").strip().lower() in ("true", "1", "yes"):
        pytest.fail(f"{INSTALL_HINT}; CI=true: the page tests must run in CI", pytrace=False)
    pytest.skip(INSTALL_HINT)
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage")
# what Chromium answers to an evaluation whose document is replaced while it runs (navigation, reload)
_NAVIGATION_ERRORS = ("Inspected target navigated or closed", "Execution context was destroyed",
                      "Cannot find context with specified id")


def chromium_command(profile: Path, *extra: str) -> list[str]:
    """The Chromium command line every page test uses, with a fresh profile folder."""
    return [require_chromium(), *FLAGS, f"--user-data-dir={profile}", *extra]


class BrowserError(AssertionError):
    pass


def dump_dom(url: str, profile: Path, *extra: str, timeout: float = 90.0) -> tuple[str, str]:
    """``chromium --dump-dom URL``: the page's DOM once it has run, and Chromium's stderr.

    Headless Chromium sometimes prints the whole DOM and then hangs on its way out (seen on the shared dev
    box under load: the test waited 90 s with the complete DOM already on stdout). So the DOM is read as it
    comes and Chromium is stopped once ``</html>`` has arrived."""
    log = Path(profile).parent / f"{Path(profile).name}.stderr"
    with open(log, "wb") as err:
        proc = subprocess.Popen(chromium_command(profile, *extra, "--dump-dom", url), stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=err)
        out, deadline = b"", time.monotonic() + timeout
        try:
            os.set_blocking(proc.stdout.fileno(), False)
            while b"</html>" not in out and time.monotonic() < deadline:
                chunk = proc.stdout.read(1 << 16)  # None: nothing yet; b"": Chromium closed stdout
                if chunk:
                    out += chunk
                elif chunk == b"" or proc.poll() is not None:
                    out += proc.stdout.read() or b""
                    break
                else:
                    time.sleep(0.02)
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
            proc.stdout.close()
    return out.decode("utf-8", "replace"), log.read_text(errors="replace")


class Browser:
    """One headless Chromium with one page. ``with Browser(tmp_path) as b: b.goto(url); b.eval("1+1")``."""

    def __init__(self, profile: Path, timeout: float = 30.0, width: int = 1280, height: int = 900) -> None:
        self.timeout = timeout
        r, self._w = os.pipe()
        self._r, w = os.pipe()
        # the child's fd 3 reads our commands, its fd 4 writes the answers (bash: its ends moved above 9 first, so
        # the shell's redirections cannot overwrite one with the other)
        to_chrome_r, from_chrome_w = fcntl.fcntl(r, fcntl.F_DUPFD, 10), fcntl.fcntl(w, fcntl.F_DUPFD, 10)
        os.close(r)
        os.close(w)

        cmd = chromium_command(profile, "--remote-debugging-pipe", f"--window-size={width},{height}", "about:blank")
        shell = f'exec "$@" 3<&{to_chrome_r} 4>&{from_chrome_w} {to_chrome_r}<&- {from_chrome_w}>&-'
        self._log = open(Path(profile).parent / f"{Path(profile).name}.stderr", "wb")
        self.proc = subprocess.Popen([shutil.which("bash") or "/bin/bash", "-c", shell, "bash", *cmd],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._log,
                                     pass_fds=(to_chrome_r, from_chrome_w))
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime"):
            self.send(f"{domain}.enable", session=True)

    # ------------------------------------------------------------------------------------------ protocol
    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise BrowserError(f"Chromium did not answer (exit status {self.proc.poll()})")
            chunk = os.read(self._r, 1 << 16)
            if not chunk:
                raise BrowserError(f"Chromium closed the pipe (exit status {self.proc.poll()})")
            self._buf += chunk
        msg, _, self._buf = self._buf.partition(b"\0")
        return json.loads(msg)

    def send(self, method: str, params: dict | None = None, session: bool = False) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            got = self._read_message(deadline)
            if got.get("id") == self._id:
                if "error" in got:
                    raise BrowserError(f"{method}: {got['error']}")
                return got.get("result", {})
            self.events.append(got)

    def eval(self, expression: str):
        """The value of a JavaScript expression in the page (promises are awaited); page exceptions raise."""
        res = self.send("Runtime.evaluate", {"expression": expression, "awaitPromise": True, "returnByValue": True},
                        session=True)
        if "exceptionDetails" in res:
            d = res["exceptionDetails"]
            raise BrowserError(f"{expression[:80]}: {d.get('exception', {}).get('description') or d.get('text')}")
        return res["result"].get("value")

    def wait_for(self, expression: str, timeout: float | None = None, poll: float = 0.05, navigating: bool = False):
        """Poll until the expression is truthy; return its value. ``navigating``: the page is being (re)loaded, so an
        evaluation that Chromium drops because the old document went away (a race with the navigation) is retried."""
        deadline = time.monotonic() + (timeout or self.timeout)
        while True:
            try:
                value = self.eval(expression)
            except BrowserError as e:
                if not (navigating and any(m in str(e) for m in _NAVIGATION_ERRORS)):
                    raise
                value = None
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"timed out waiting for {expression!r} (last value {value!r})")
            time.sleep(poll)

    # ------------------------------------------------------------------------------------------ a user
    def goto(self, url: str) -> None:
        self.send("Page.navigate", {"url": url}, session=True)
        self.wait_for("document.readyState === 'complete'", navigating=True)

    def reload(self) -> None:
        self.eval("window.__before_reload = 1")
        self.send("Page.reload", {"ignoreCache": True}, session=True)
        self.wait_for("document.readyState === 'complete' && window.__before_reload === undefined", navigating=True)

    def key(self, key: str, code: str | None = None, keycode: int = 0, modifiers: int = 0, text: str = "") -> None:
        """Press and release one key (``modifiers``: 1 Alt, 2 Ctrl, 4 Meta, 8 Shift)."""
        base = {"key": key, "code": code or key, "windowsVirtualKeyCode": keycode, "modifiers": modifiers}
        self.send("Input.dispatchKeyEvent", {"type": "keyDown" if text else "rawKeyDown", "text": text, **base},
                  session=True)
        self.send("Input.dispatchKeyEvent", {"type": "keyUp", **base}, session=True)

    def rect(self, selector: str) -> tuple[float, float, float, float]:
        """Scroll the element into view; its (left, top, width, height) in the viewport's CSS pixels."""
        r = self.eval(f"(() => {{ const e = document.querySelector({json.dumps(selector)}); if (!e) return null; "
                      f"e.scrollIntoView({{block: 'center'}}); const r = e.getBoundingClientRect(); "
                      f"return [r.left, r.top, r.width, r.height]; }})()")
        if r is None:
            raise BrowserError(f"no element {selector!r} on the page")
        return tuple(r)

    def centre(self, selector: str) -> tuple[float, float]:
        x, y, w, h = self.rect(selector)
        return x + w / 2, y + h / 2

    def mouse(self, kind: str, x: float, y: float, buttons: int = 1) -> None:
        self.send("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, "button": "left", "buttons": buttons,
                                               "clickCount": 1}, session=True)

    def click(self, selector: str) -> None:
        x, y = self.centre(selector)
        self.mouse("mousePressed", x, y)
        self.mouse("mouseReleased", x, y, buttons=0)

    def drag(self, start: tuple[float, float], end: tuple[float, float], steps: int = 5) -> None:
        self.mouse("mouseMoved", *start, buttons=0)
        self.mouse("mousePressed", *start)
        for i in range(1, steps + 1):
            self.mouse("mouseMoved", start[0] + (end[0] - start[0]) * i / steps,
                       start[1] + (end[1] - start[1]) * i / steps)
        self.mouse("mouseReleased", *end, buttons=0)

    # ------------------------------------------------------------------------------------------ lifetime
    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    os.write(self._w, json.dumps({"id": self._id + 1, "method": "Browser.close"}).encode() + b"\0")
                except OSError:
                    pass
                try:
                    self.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=10)
        finally:
            for fd in (self._w, self._r):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._log.close()

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
