"""Values of the right type that are wrong fail in one line, naming the key (or file) and the value, before any
training: a value a component's constructor rejects, data with one action per object, a fit of zero epochs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from manipred.core import registry
from manipred.apps.cli import main
from manipred.features.datamodule import SequenceDataModule
from manipred.core.errors import ConfigError
from manipred.models.module import ManipulationModule
from tests.conftest import PINNED_RULE, make_feature_dataset

MODULE = "manipred.models.module.ManipulationModule"


def write_config(tmp: Path, root: Path, heads: dict | None = None, **extra) -> Path:
    init = {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}, **({"heads": heads} if heads else {})}
    cfg = {"plots": False, "decision": PINNED_RULE,
           "trainer": {"max_epochs": 1, "default_root_dir": str(tmp / "run"), "accelerator": "cpu", "logger": False},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "cache_dir": str(tmp / "cache")},
           "model": {"class_path": MODULE, "init_args": init}, **extra}
    path = tmp / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def feats(tmp_path_factory) -> Path:
    return make_feature_dataset(tmp_path_factory.mktemp("values") / "feats", subjects=2, reps=1)


@pytest.fixture(scope="module")
def one_action(tmp_path_factory) -> Path:
    return make_feature_dataset(tmp_path_factory.mktemp("one") / "one", subjects=2, reps=2, actions={"cup": ["drink"]})


@pytest.fixture
def no_data_read(monkeypatch) -> list:
    """Records every time the data module would read the dataset (the checks must come before)."""
    calls: list = []
    real = SequenceDataModule.load
    monkeypatch.setattr(SequenceDataModule, "load", lambda self: calls.append(1) or real(self))
    return calls


def one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("Seed set")]
    assert len(err) == 1, err
    assert err[0].startswith("manipred: error: ") and "Traceback" not in err[0]
    return err[0]


# -- 1. a value the constructor rejects --------------------------------------------------------------------
@pytest.mark.parametrize("option, value, expected", [
    ("--model.init_args.optimizer.init_args.lr", "-1", "model.init_args.optimizer: lr=-1.0: Invalid learning rate"),
    ("--model.init_args.encoder.hidden", "0",
     "model.init_args.encoder: hidden=0, proj=8: hidden_size must be greater than zero"),
    ("--model.init_args.encoder.dropout", "1.5", "model.init_args.encoder: hidden=8, proj=8, dropout=1.5: dropout probability"),
])
def test_rejected_value_is_one_line_before_data(option, value, expected, feats, tmp_path, capsys, no_data_read):
    """Seen failing before registry.construct (a torch traceback, exit 1) and, with the parse-time hook
    removed, after the data had been read."""
    assert main(["fit", "--config", str(write_config(tmp_path, feats)), option, value]) == 2
    assert expected in one_error_line(capsys)
    assert no_data_read == []
    assert not (tmp_path / "run").exists()


def test_baseline_value_names_its_key_before_data(feats, tmp_path, capsys, no_data_read):
    """A component's own ConfigError gets the key in front; BaselineModule builds its baseline at parse time."""
    cfg = write_config(tmp_path, feats)
    argv = ["fit", "--config", str(cfg), "--model", "{class_path: manipred.models.baselines.module.BaselineModule, "
            "init_args: {baseline: {name: svm, window: 0}}}"]
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert "error: model.init_args.baseline: baseline 'svm': window must be an integer >= 1, got 0" in line
    assert no_data_read == []


def test_rejected_decision_value_before_data(feats, tmp_path, capsys, no_data_read):
    """The decision rule is built at parse time too (it was first built after training)."""
    cfg = write_config(tmp_path, feats)
    assert main(["fit", "--config", str(cfg), "--decision", "{name: stable, k: 0, threshold: 0.5}"]) == 2
    assert "error: decision: decision rule: k must be an integer >= 1, got 0" in one_error_line(capsys)
    assert no_data_read == []


def test_plugin_component_is_covered(tmp_path, feats, capsys, no_data_read):
    """A plugin's encoder, unknown to manipred, gets the same one line (the mechanism is in the registry's
    build, not in a list of known arguments)."""
    plugin = tmp_path / "strict_plugin.py"
    plugin.write_text(
        "from manipred.models.encoders import LSTMEncoder\nfrom manipred.core.registry import register\n\n"
        "@register('encoder', 'strict_lstm')\nclass Strict(LSTMEncoder):\n"
        "    def __init__(self, input_dim: int, hidden: int = 8, width: int = 3) -> None:\n"
        "        if width % 2 == 0:\n            raise ValueError(f'width must be odd, got {width}')\n"
        "        super().__init__(input_dim, hidden=hidden, proj=8)\n")
    cfg = write_config(tmp_path, feats)
    argv = ["fit", "--config", str(cfg), "--plugins", str(plugin), "--model.init_args.encoder",
            "{name: strict_lstm, width: 4}"]
    assert main(argv) == 2
    assert "model.init_args.encoder: width=4: width must be odd, got 4" in one_error_line(capsys)
    assert no_data_read == []


def test_optimizer_built_by_the_module_names_its_key():
    """Built from Python (no parse-time check), the optimizer's rejected value is still one line."""
    import functools

    from manipred.core.contract import Dims

    module = ManipulationModule(encoder={"name": "gru", "hidden": 4, "proj": 4},
                                optimizer=functools.partial(torch.optim.SGD, lr=-2.0, momentum=0.0))
    module.build(Dims(5, ["cup/drink", "cup/pound"], 4, ["ring", "middle", "pointer", "thumb"]))
    with pytest.raises(ConfigError, match=r"^model.init_args.optimizer: lr=-2.0: Invalid learning rate"):
        module.configure_optimizers()


def test_registry_build_names_where_and_values():
    @registry.register("decision", "_test_picky")
    def picky(level: int = 1, label: str = "x"):
        """test factory"""
        if level < 1:
            raise TypeError("level must be positive")
        return level

    with pytest.raises(ConfigError) as e:
        registry.build("decision", {"name": "_test_picky", "level": 0, "label": "x"}, where="decision")
    assert str(e.value) == "decision: level=0: level must be positive"  # label is its default: not named
    with pytest.raises(ConfigError, match=r"^decision '_test_picky': level=-2: level must be positive$"):
        registry.build("decision", {"name": "_test_picky", "level": -2})


def test_dry_build_leaves_size_dependent_errors_to_the_real_build():
    """An error that depends on the stand-in input size (here: input_dim must be a multiple of 7) is not
    reported at parse time; the real build with the data's size works. Seen failing with one stand-in size.
    The dry build also leaves the global RNG as it was."""
    @registry.register("encoder", "_test_sevens")
    class Sevens(torch.nn.Module):
        def __init__(self, input_dim: int, hidden: int = 4) -> None:
            super().__init__()
            if input_dim % 7:
                raise ValueError(f"input_dim {input_dim} is not a multiple of 7")
            self.out_dim, self.lin = hidden, torch.nn.Linear(input_dim, hidden)

    state = torch.random.get_rng_state()
    ManipulationModule.check_values({"encoder": {"name": "_test_sevens"}})
    assert torch.equal(state, torch.random.get_rng_state())
    with pytest.raises(ConfigError, match="model.init_args.encoder: hidden=0: hidden_size must be greater"):
        ManipulationModule.check_values({"encoder": {"name": "gru", "hidden": 0}})
    from manipred.models.network import ManipulationNet

    assert ManipulationNet(14, 3, 4, {"name": "_test_sevens"}, {"action": "action"}).encoder.out_dim == 4


# -- 2. data an action classifier cannot use -------------------------------------------------------------
@pytest.mark.parametrize("command", ["fit", "test", "validate"])
def test_one_action_per_object_is_one_line(command, one_action, tmp_path, capsys):
    """Seen failing before check_classes: a torchmetrics traceback (num_classes larger than 1)."""
    assert main([command, "--config", str(write_config(tmp_path, one_action))]) == 2
    line = one_error_line(capsys)
    assert f"{one_action / 'dataset.json'}: object 'cup' declares 1 action(s)" in line
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_force_only_model_uses_one_action_data(one_action, tmp_path, capsys):
    """Seen failing while the module built its frame-accuracy metric without an action head."""
    assert main(["fit", "--config", str(write_config(tmp_path, one_action, heads={"force": "force"}))]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert np.isfinite(metrics["force_mae"])


def test_import_and_validate_warn_about_one_action(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    for i in range(2):
        np.save(src / f"x{i}.npy", np.random.default_rng(i).normal(size=(6, 3)).astype(np.float32))
    (tmp_path / "labels.csv").write_text("file,object,action\nx0.npy,cup,drink\nx1.npy,cup,drink\n")
    out = tmp_path / "imported"
    assert main(["import", "features", str(src), "--labels", str(tmp_path / "labels.csv"), "--out", str(out)]) == 0
    warning = f"warning: {out / 'dataset.json'}: object 'cup' declares 1 action(s)"
    assert warning in capsys.readouterr().err
    assert main(["validate", str(out)]) == 0
    assert warning in capsys.readouterr().err


# -- 3. a fit that trains nothing --------------------------------------------------------------------------
@pytest.mark.parametrize("option", ["--trainer.max_epochs=0", "--trainer.max_steps=0",
                                    "--trainer.limit_train_batches=0"])
def test_fit_that_trains_nothing_is_refused(option, feats, tmp_path, capsys, no_data_read):
    """Seen failing before check_training: the untrained model was tested and its metrics written."""
    assert main(["fit", "--config", str(write_config(tmp_path, feats)), option]) == 2
    line = one_error_line(capsys)
    key = option[2:].split("=")[0]
    assert f"error: {key} 0" in line and "fit would train nothing" in line and "--eval_untrained true" in line
    assert no_data_read == [] and not (tmp_path / "run").exists()


def test_eval_untrained_says_so(feats, tmp_path, capsys):
    cfg = write_config(tmp_path, feats)
    assert main(["fit", "--config", str(cfg), "--trainer.max_epochs", "0", "--eval_untrained", "true"]) == 0
    assert "UNTRAINED weights" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert next(iter(metrics)) == "untrained" and metrics["untrained"] is True
    first = (tmp_path / "run" / "report.md").read_text().splitlines()[0]
    assert first.startswith("# ") and "UNTRAINED weights" in first


def test_a_trained_fit_is_not_marked(feats, tmp_path, capsys):
    """eval_untrained only allows zero epochs: with epochs to train the results are a trained model's."""
    cfg = write_config(tmp_path, feats)
    assert main(["fit", "--config", str(cfg), "--eval_untrained", "true"]) == 0
    assert "untrained" not in json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "UNTRAINED" not in (tmp_path / "run" / "report.md").read_text()


def test_crossval_aggregate_of_untrained_folds_says_so():
    """crossval passes --eval_untrained to every fold's fit; its aggregate keeps the marker (first) and the
    report's first line."""
    from manipred.evaluation.folds import aggregate
    from manipred.evaluation.report import render_report

    agg = aggregate([{"untrained": True, "acc_video": 0.5}, {"untrained": True, "acc_video": 0.7}])
    assert next(iter(agg)) == "untrained" and agg["untrained"] is True
    assert "UNTRAINED weights" in render_report(agg, "manipred crossval: cv").splitlines()[0]
    assert "UNTRAINED" not in render_report(aggregate([{"acc_video": 0.5}]), "manipred crossval: cv")
