"""Typed configuration: every component spec is checked against its component's signature while
the config is parsed, so a typo fails in one line with the closest names before anything is built or read;
``--print_config`` shows each component's resolved arguments; ``crossval`` takes fit's dotted overrides."""
from __future__ import annotations

import inspect
import json
import sys

import pytest
import yaml

from manipred.core import registry
from manipred.apps.cli import main
from tests.conftest import REPO

PARSEABLE = sorted(p for p in (REPO / "configs").rglob("*.yaml") if "sweeps" not in p.parts)
SWEEPS = sorted((REPO / "configs" / "sweeps").glob("*.yaml"))


def _config(tmp_path, **extra):
    """A config whose data would be generated under tmp/synth and cached under tmp/cache if anything read it."""
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "synth", "preset": "tiny", "root": str(tmp_path / "synth")},
                    "tracker": "camshift", "cache_dir": str(tmp_path / "cache")},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8},
                                   "heads": {"action": {"name": "action"}}}}, **extra}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


PLUGIN = '''
from manipred.core.registry import register
from manipred.models.encoders import LSTMEncoder


@register("encoder", "typed_plugin_lstm")
class PluginLSTM(LSTMEncoder):
    """A plugin encoder with one extra typed argument."""

    def __init__(self, input_dim: int, hidden: int = 16, gain: float = 1.0) -> None:
        super().__init__(input_dim, hidden=hidden)
        self.gain = gain
'''

# (id, extra command-line options, text the one error line must contain: the closest name)
TYPOS = [
    ("encoder-arg", ["--model.init_args.encoder.hiden", "3"], "encoder 'lstm' has no argument 'hiden'; did you mean 'hidden'?"),
    ("encoder-arg-type", ["--model.init_args.encoder.hidden", "wide"], "argument 'hidden': expected int, got 'wide'"),
    ("head-name", ["--model.init_args.heads", "{action: {name: acton}}"], "unknown head 'acton'; did you mean 'action'"),
    ("model-key", ["--model.init_args.encodr", "{name: lstm}"], "does not accept option 'encodr'; did you mean 'encoder'?"),
    ("data-choice", ["--data.label_space", "objet"], "data.label_space: 'objet' is not one of 'object', 'all'; did you mean 'object'?"),
    ("data-split", ["--data.split", "lso"], "did you mean 'loso'?"),
    ("data-key", ["--data.batch_sise", "3"], "does not accept option 'data.batch_sise'; did you mean 'data.batch_size'?"),
    ("crop-key", ["--data.crop", "{scal: 2}"], "data.crop: unknown key 'scal'; did you mean 'scale'?"),
    ("tracker-name", ["--data.tracker", "camshfit"], "unknown tracker 'camshfit'; did you mean 'camshift'"),
    ("tracker-arg", ["--data.tracker.h_binz", "8"], "tracker 'camshift' has no argument 'h_binz'; did you mean 'h_bins'?"),
    ("backbone-choice", ["--data.backbone", "{name: vgg16, precision: bf61}"],
     "backbone 'vgg16' argument 'precision': expected one of 'fp32', 'bf16', 'bf16-autocast', 'auto', got 'bf61'; did you mean 'bf16'?"),
    ("eval-key", ["--eval.stable_frame", "3"], "does not accept option 'eval.stable_frame'; did you mean 'eval.stable_frames'?"),
    ("decision-arg", ["--decision", "{name: threshold, confidense: top}"], "no argument 'confidense'; did you mean 'confidence'?"),
    ("decision-choice", ["--decision", "{name: threshold, confidence: margn}"], "got 'margn'; did you mean 'margin'?"),
    ("tuning-choice", ["--tuning.objective", "hn"], "tuning.objective: 'hn' is not one of 'hm', 'cost'"),
    ("trainer-key", ["--trainer.max_epoch", "1"], "does not accept option 'trainer.max_epoch'; did you mean 'trainer.max_epochs'?"),
    ("plugin-arg", ["--model.init_args.encoder", "{name: typed_plugin_lstm, gian: 2}"],
     "encoder 'typed_plugin_lstm' has no argument 'gian'; did you mean 'gain'?"),
    ("plugin-arg-type", ["--model.init_args.encoder", "{name: typed_plugin_lstm, gain: loud}"],
     "argument 'gain': expected float, got 'loud'"),
]


@pytest.mark.parametrize("case", TYPOS, ids=[c[0] for c in TYPOS])
def test_typo_fails_at_parse_time_in_one_line(case, tmp_path, capsys):
    """Broken on purpose: without ``resolve_specs`` in ``ManipredCLI.parse_arguments`` the tracker-arg case
    failed (the override lost the spec's name; the constructors' own checks still caught the others, later);
    with ``allow_abbrev`` back to True, ``--trainer.max_epoch``/``--eval.stable_frame`` were taken as prefixes
    of max_epochs/stable_frames and trained (both cases failed)."""
    name, extra, expected = case
    plugin = tmp_path / "plugin.py"
    plugin.write_text(PLUGIN)
    rc = main(["fit", "--config", str(_config(tmp_path)), "--plugins", str(plugin), *extra])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2
    assert len(err) == 1, err
    assert err[0].startswith("manipred: error: ") and expected in err[0], err[0]
    for nothing in ("run", "synth", "cache"):  # nothing was built, read or written
        assert not (tmp_path / nothing).exists(), nothing


def test_typo_in_config_file_fails_in_one_line(tmp_path, capsys):
    typo = tmp_path / "typo.yaml"
    typo.write_text("eval: {stable_frame: 3}\n")
    assert main(["fit", "--config", str(_config(tmp_path)), "--config", str(typo)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["manipred: error: manipred fit does not accept option 'eval.stable_frame'; did you mean "
                   "'eval.stable_frames'?"]
    assert not (tmp_path / "run").exists()


def _print_config(args, capsys) -> dict:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["fit", *args, "--print_config"])
    assert e.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def _full(kind: str, shown: dict) -> None:
    """``shown`` is a resolved ``kind`` spec: its name plus every argument of the factory's signature."""
    assert isinstance(shown, dict), shown
    factory = registry.entry(kind, shown["name"]).factory
    params = {n for n, p in inspect.signature(factory).parameters.items()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n != "self"}
    assert set(shown) == {"name"} | (params - registry.SUPPLIED.get(kind, frozenset())), (kind, shown)


def _check_resolved(out: dict) -> None:
    data = out["data"]
    for kind in ("dataset", "tracker", "backbone"):
        _full(kind, data[kind])
    init = out["model"]["init_args"]
    if "encoder" in init:
        _full("encoder", init["encoder"])
        for spec in init["heads"].values():
            _full("head", spec)
    if "baseline" in init:
        _full("baseline", init["baseline"])
    assert set(out["eval"]) >= {"stable_frames", "stable_prob", "touch_offsets"}  # the eval dataclass, in full


@pytest.mark.parametrize("cfg", PARSEABLE, ids=lambda p: p.relative_to(REPO / "configs").as_posix())
def test_print_config_shows_resolved_components(cfg, capsys):
    """Broken on purpose: skipping ``resolve_specs`` printed the specs as written (``dataset: {name: synth,
    preset: quickstart, root: ...}``, no defaults): quickstart.yaml and mad_vf.yaml, the two tried, failed."""
    _check_resolved(_print_config(["--config", str(cfg)], capsys))


@pytest.mark.parametrize("sweep", SWEEPS, ids=lambda p: p.name)
def test_sweep_parameters_are_fit_overrides(sweep, capsys):
    """Each swept key, set to one of its values, is a dotted override fit accepts, and shows resolved."""
    spec = yaml.safe_load(sweep.read_text())
    args = ["--config", str(REPO / "configs" / "quickstart.yaml")]
    for key, space in spec["parameters"].items():
        value = space[0] if isinstance(space, list) else space.get("values", [space.get("min")])[0] \
            if isinstance(space, dict) else space
        args += [f"--{key}", json.dumps(value)]
    out = _print_config(args, capsys)
    _check_resolved(out)
    first = next(iter(spec["parameters"]))
    assert str(out["model"]["init_args"]["encoder"][first.rpartition(".")[2]]) == str(spec["parameters"][first][0])


def test_dotted_override_of_a_spec_written_by_name(tmp_path, capsys):
    """``tracker: camshift`` in the file and ``--data.tracker.h_bins 8`` on the command line: the override
    keeps the name (jsonargparse alone turned the spec into ``{h_bins: '8'}``, which has no name)."""
    out = _print_config(["--config", str(_config(tmp_path)), "--data.tracker.h_bins", "8",
                         "--model.init_args.heads.action.weight", "2", "--model.init_args.encoder.hidden", "32"], capsys)
    assert out["data"]["tracker"]["name"] == "camshift" and out["data"]["tracker"]["h_bins"] == 8
    assert out["model"]["init_args"]["heads"]["action"] == {"name": "action", "weight": 2.0, "label_smoothing": 0.0,
                                                            "objective": "frame", "early": 1.0}
    assert out["model"]["init_args"]["encoder"]["hidden"] == 32 and out["model"]["init_args"]["encoder"]["proj"] == 8


def test_print_config_refuses_a_typo(tmp_path, capsys):
    assert main(["fit", "--config", str(_config(tmp_path)), "--model.init_args.encoder.hiden", "3",
                 "--print_config"]) == 2
    assert "did you mean 'hidden'?" in capsys.readouterr().err


def test_resolve_fills_defaults_and_leaves_supplied_arguments_out():
    assert registry.resolve("encoder", "lstm") == {"name": "lstm", "hidden": 64, "proj": 64, "layers": 1,
                                                   "dropout": 0.0}
    assert registry.resolve("head", {"name": "force", "weight": "2"}) == {"name": "force", "weight": 2.0}
    assert registry.resolve("encoder", {"class_path": "manipred.models.encoders.GRUEncoder",
                                        "init_args": {"hidden": 4}})["init_args"]["hidden"] == 4


def test_parse_config_reads_args_not_sys_argv(tmp_path, monkeypatch):
    """``run_lightning``/``parse_config`` pass ``args=`` to LightningCLI: a stray sys.argv changes nothing."""
    from manipred.training.lightning_cli import parse_config

    monkeypatch.setattr(sys, "argv", ["manipred", "--trainer.bogus", "1"])
    cfg = parse_config(["fit", "--config", str(_config(tmp_path)), "--trainer.max_epochs", "5"])
    assert cfg.trainer.max_epochs == 5 and sys.argv == ["manipred", "--trainer.bogus", "1"]


def test_crossval_typo_fails_before_the_first_fold(tmp_path, capsys):
    """Broken on purpose (main's commands.py, whose crossval parser declared --trainer/--model as opaque
    options): one line still, but only after the synthetic data had been generated (this test failed)."""
    rc = main(["crossval", "--config", str(_config(tmp_path)), "--out", str(tmp_path / "cv"),
               "--model.init_args.encoder.hiden", "3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "did you mean 'hidden'?" in err[0], err
    assert not (tmp_path / "cv").exists() and not (tmp_path / "synth").exists()


@pytest.mark.slow
def test_crossval_takes_fits_dotted_overrides(tmp_path):
    """``crossval --trainer.max_epochs 1 --model.init_args.encoder.hidden 8 --data.fold s1``: the fold's fit ran
    with them (``--data.fold`` on crossval's command line: only that fold).
    With main's commands.py (opaque ``--trainer``/``--model`` options), ``crossval --config
    configs/quickstart.yaml --trainer.max_epochs 1`` ended in ``ValueError: dictionary update sequence element
    #0 has length 10; 2 is required`` (checked by hand; this test then fails the same way)."""
    import torch

    from tests.conftest import make_feature_dataset

    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=2)
    cfg = {"plots": False, "trainer": {"max_epochs": 3, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 4, "proj": 8}}},
           "tuning": {"k_inner": 2}}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "cv"
    # --lockstep false: the Lightning fit, whose model.ckpt records the epochs it trained (lockstep's records 0)
    assert main(["crossval", "--config", str(path), "--out", str(out), "--data.fold", "s1",
                 "--trainer.max_epochs", "1", "--model.init_args.encoder.hidden", "8", "--lockstep", "false"]) == 0
    folds = sorted((out / "folds").iterdir())
    assert [f.name for f in folds] == ["subject_s1"]
    for f in folds:
        saved = yaml.safe_load(sorted(f.glob("lightning_logs/version_*/config.yaml"))[-1].read_text())
        assert saved["trainer"]["max_epochs"] == 1
        assert saved["model"]["init_args"]["encoder"]["hidden"] == 8
        ckpt = torch.load(f / "model.ckpt", map_location="cpu", weights_only=False)
        assert ckpt["epoch"] == 1 and ckpt["hyper_parameters"]["encoder"]["hidden"] == 8
    assert not (tmp_path / "run").exists()  # --out wins over the config's default_root_dir


def test_crossval_data_fold_means_only_that_fold(tmp_path, feature_dataset, capsys):
    cfg = {"trainer": {"default_root_dir": str(tmp_path / "run")},
           "data": {"dataset": {"name": "manifest", "root": str(feature_dataset)}}}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["crossval", "--config", str(path), "--data.fold=s9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown fold 's9'" in err[0], err
    assert main(["crossval", "--config", str(path), "--data.fold", "s1", "--folds", "[s0]"]) == 2
    assert "give --folds or --data.fold, not both" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
