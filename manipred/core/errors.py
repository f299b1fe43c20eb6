"""The one exception type users see: a one-line message naming what and where."""
from __future__ import annotations


class ManipredError(Exception):
    """A user-facing error. The CLI prints ``manipred: error: <message>`` and exits 2, no traceback."""


class ConfigError(ManipredError):
    """A configuration value (a registry name, an init argument) is wrong."""


class DataError(ManipredError):
    """A dataset file, row or field is wrong."""


def one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    first = lines[0] if lines else type(text).__name__
    if first.endswith(":") and len(lines) > 1:
        first = f"{first} {lines[1]}"
    # jsonargparse nests the real reason under "Errors:" / "- ..." lines: keep the most specific one
    detail = next((ln[2:] for ln in lines[1:] if ln.startswith("- ") and "Expected a <class 'NoneType'>" not in ln), "")
    return f"{first} ({detail})" if detail and detail not in first else first

def user_error(e: BaseException) -> ManipredError | None:
    """The ManipredError behind ``e`` (itself, or its cause/context chain), if any."""
    seen, chain = set(), []
    while e is not None and id(e) not in seen:
        if isinstance(e, ManipredError):
            return e
        seen.add(id(e))
        chain.append(e)
        e = e.__cause__ or e.__context__
    top = chain[0]
    if any(c.__name__ == "ArgumentError" for c in type(top).__mro__):  # argparse's or jsonargparse's
        return ManipredError(one_line(str(top)) + "; see --help")
    if isinstance(top, OSError) and top.filename:
        return ManipredError(f"{top.filename}: {top.strerror or top}")
    return None
