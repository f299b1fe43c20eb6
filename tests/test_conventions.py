"""Small conventions with one home each: the "object/action" class name (``manipred.core.contract``), the file-name
sanitiser (``manipred.core.io``), the finger order (``contract.FINGERS``) and small modules (< 450 lines)."""
from __future__ import annotations

import re

from manipred.core.contract import FINGERS, class_name, split_class
from manipred.core.io import safe_filename
from tests.conftest import REPO

PACKAGE = REPO / "manipred"
MAX_LINES = 450
# vendored or generated modules that may be longer (none today); name each with the reason
LONG_OK: dict[str, str] = {}


def _sources():
    return sorted(PACKAGE.rglob("*.py"))


def test_class_name_round_trip():
    assert class_name("cup", "poke a hole") == "cup/poke a hole"
    assert split_class("cup/poke a hole") == ("cup", "poke a hole")
    assert split_class("knife/a/b") == ("knife", "a/b")  # only the first "/" separates the object
    assert split_class("drink") == ("", "drink")
    assert FINGERS == ("ring", "middle", "pointer", "thumb")


def test_safe_filename_keeps_length_and_safe_characters():
    assert safe_filename("s01/cup drink:01") == "s01_cup_drink_01"
    assert safe_filename("hidden=8-lr=0.01", keep="-_.=,+") == "hidden=8-lr=0.01"
    assert safe_filename("a/b", keep="-_.=,+") == "a_b"


def test_conventions_have_one_home():
    """Nobody splits or joins class names, sanitises file names or spells the finger list by hand. Broken on
    purpose once: a ``name.split("/", 1)`` put back into evaluation/report.py made this fail."""
    rules = [(re.compile(r"""\.(split|partition)\(\s*["']/["']"""), "contract.split_class", "contract.py"),
             (re.compile(r"""\{[^{}]*\b(o|obj|object)\b[^{}]*\}/\{[^{}]*\b(a|act|action)\b[^{}]*\}"""),
              "contract.class_name", "contract.py"),
             (re.compile(r"isalnum\(\) or c in"), "io.safe_filename", "io.py"),
             (re.compile(r"""["']ring["'],\s*["']middle["']"""), "contract.FINGERS", "contract.py")]
    bad = []
    for path in _sources():
        rel = path.relative_to(REPO).as_posix()
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for rx, home, where in rules:
                if rx.search(line) and not rel.endswith(where):
                    bad.append(f"{rel}:{n}: use {home}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_no_module_over_450_lines():
    """Keep files small (house rule). Broken on purpose once: MAX_LINES = 400 listed online/predictor.py."""
    long = {p.relative_to(REPO).as_posix(): n for p in _sources()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    unexpected = {k: v for k, v in long.items() if k not in LONG_OK}
    assert not unexpected, f"modules over {MAX_LINES} lines (split them by what they hold): {unexpected}"
    assert set(LONG_OK) <= {p.relative_to(REPO).as_posix() for p in _sources()}, "LONG_OK names a missing file"
