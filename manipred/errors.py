"""The one exception type users see: a one-line message naming what and where."""
from __future__ import annotations


class ManipredError(Exception):
    """A user-facing error. The CLI prints ``manipred: error: <message>`` and exits 2, no traceback."""


class ConfigError(ManipredError):
    """A configuration value (a registry name, an init argument) is wrong."""


class DataError(ManipredError):
    """A dataset file, row or field is wrong."""
