import pytest

from manipred.core import registry
from manipred.core.errors import ConfigError


def test_builtin_kinds_and_names():
    for kind in ("backbone", "tracker", "encoder", "head", "baseline", "dataset"):
        assert kind in registry.kinds()
    assert "hog" in registry.names("backbone")
    assert registry.names("encoder", "l*") == ["lstm"]
    assert registry.describe("encoder", "lstm")


def test_register_build_and_override_args():
    @registry.register("encoder", "test_dummy")
    class Dummy:
        """A dummy for the registry test."""

        def __init__(self, width: int = 3):
            self.width = width

    assert registry.build("encoder", "test_dummy").width == 3
    assert registry.build("encoder", {"name": "test_dummy", "width": 7}).width == 7
    assert registry.describe("encoder", "test_dummy") == "A dummy for the registry test."


def test_class_path_spec_builds_anything_importable():
    obj = registry.build("encoder", {"class_path": "collections.OrderedDict", "init_args": {}})
    assert type(obj).__name__ == "OrderedDict"


def test_unknown_name_suggests_closest():
    with pytest.raises(ConfigError) as e:
        registry.build("encoder", "lstn")
    msg = str(e.value)
    assert "unknown encoder 'lstn'" in msg and "'lstm'" in msg and "\n" not in msg


def test_unknown_argument_is_named():
    with pytest.raises(ConfigError, match="no argument 'hiden'.*'hidden'"):
        registry.split_spec("encoder", {"name": "lstm", "hiden": 3})


def test_unknown_kind():
    with pytest.raises(ConfigError, match="unknown component kind"):
        registry.names("backbones")


def test_string_overrides_are_coerced_to_annotated_types():
    _, kwargs, _ = registry.split_spec("encoder", {"name": "lstm", "hidden": "16", "dropout": "0.1"})
    assert kwargs == {"hidden": 16, "dropout": 0.1}
    with pytest.raises(ConfigError, match="argument 'hidden': expected int, got 'wide'"):
        registry.split_spec("encoder", {"name": "lstm", "hidden": "wide"})
