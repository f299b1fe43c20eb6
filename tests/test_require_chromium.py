"""``tests.browser.require_chromium``: without Chromium a page test skips with the install hint, and fails
under ``CI=true`` (as ``.ci/run`` sets it), so CI never skips the page tests."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.browser import INSTALL_HINT, require_chromium

REPO = Path(__file__).resolve().parents[1]


def _no_chromium_path(tmp_path: Path) -> str:
    """A PATH with only the Python interpreter on it (no chromium)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    (bin_dir / "python").symlink_to(sys.executable)
    return str(bin_dir)


def _outcome() -> tuple[str, str]:
    try:
        return "ran", require_chromium()
    except pytest.skip.Exception as e:
        return "skipped", str(e)
    except pytest.fail.Exception as e:
        return "failed", str(e)


def test_missing_chromium_skips_or_fails_by_ci(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", _no_chromium_path(tmp_path))
    monkeypatch.delenv("CI", raising=False)
    kind, msg = _outcome()
    assert kind == "skipped" and "apt-get install -y chromium" in msg
    monkeypatch.setenv("CI", "true")
    kind, msg = _outcome()
    assert kind == "failed" and "CI=true" in msg and "apt-get install -y chromium" in msg


def test_found_chromium_is_returned(tmp_path, monkeypatch):
    fake = tmp_path / "bin" / "chromium"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", str(fake.parent))
    monkeypatch.setenv("CI", "true")
    assert require_chromium() == str(fake)


@pytest.mark.parametrize("ci, outcome", [(None, "1 skipped"), ("true", "1 failed")])
def test_page_test_outcome_in_a_pytest_run(tmp_path, ci, outcome):
    """A page test in a real pytest run on a PATH without chromium: skipped (hint shown) or, with CI=true, failed."""
    (tmp_path / "test_page.py").write_text("from tests.browser import require_chromium\n\n\n"
                                           "def test_page():\n    require_chromium()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTEST_ADDOPTS", "PYTEST_XDIST_WORKER")}
    env.update(PATH=_no_chromium_path(tmp_path), PYTHONPATH=str(REPO))
    if ci:
        env["CI"] = ci
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-p", "no:xdist",
                        str(tmp_path / "test_page.py")], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert outcome in r.stdout, r.stdout + r.stderr
    assert INSTALL_HINT.split(" (")[0] in r.stdout
