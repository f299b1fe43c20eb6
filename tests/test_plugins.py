import sys
from importlib.metadata import EntryPoint

import pytest

from manipred.core import plugins
from manipred.core import registry
from manipred.core.errors import ConfigError
from tests.conftest import REPO


def test_plugin_folder_registers_encoder():
    plugins.load_path(REPO / "plugins")
    assert "running_mean" in registry.names("encoder")


def test_entry_point_plugin(monkeypatch, tmp_path):
    mod = tmp_path / "ep_plugin_mod.py"
    mod.write_text("from manipred.core.registry import register\n"
                   "@register('head', 'ep_head')\n"
                   "def make(in_dim: int = 1):\n    '''entry-point head'''\n    return in_dim\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = EntryPoint(name="demo", value="ep_plugin_mod", group=plugins.GROUP)
    monkeypatch.setattr(plugins, "entry_points", lambda group: [ep] if group == plugins.GROUP else [])
    assert plugins.load_entry_points() == ["demo"]
    assert "ep_head" in registry.names("head")
    sys.modules.pop("ep_plugin_mod", None)


def test_unreadable_plugin_file(tmp_path):
    bad = tmp_path / "broken.py"
    bad.write_text("def oops(:\n")
    with pytest.raises(ConfigError, match="broken.py: cannot load"):
        plugins.load_path(bad)
    with pytest.raises(ConfigError, match="not a .py file or a folder"):
        plugins.load_path(tmp_path / "missing.py")
