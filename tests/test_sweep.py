"""manipred sweep: a real 4-trial grid (2 workers) on tiny feature data, resume, failing trials, random search
reproducibility, spec errors and the W&B conversion. The sweep is run once per module and reused."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest
import yaml

from manipred.core.errors import ConfigError
from manipred.training.sweep import expand, load_spec, main, parse_spec, short_names, to_wandb_spec, trial_id
from manipred.training.sweep.overlay import check_overrides, split_overrides
from tests.conftest import PINNED_RULE, REPO, make_feature_dataset

HID, LR = "model.init_args.encoder.hidden", "model.init_args.optimizer.init_args.lr"


def _write(path, obj):
    path.write_text(yaml.safe_dump(obj, sort_keys=False))
    return path


def _base(tmp, root):
    return _write(tmp / "base.yaml", {
        "plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp / "run"), "accelerator": "cpu"},
        "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
        "model": {"class_path": "manipred.models.module.ManipulationModule",
                  "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}},
        "decision": PINNED_RULE})  # the sweep is under test, not fit's tuning


def _grid(tmp, hidden=(8, 16)):
    return _write(tmp / "grid.yaml", {"method": "grid", "metric": {"name": "acc_frame", "goal": "maximize"},
                                      "parameters": {HID: list(hidden), LR: [0.01, 0.003], "trainer.max_epochs": 1}})


def _sweep(*args):
    return subprocess.run([sys.executable, "-m", "manipred.training.sweep", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=240)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    root = make_feature_dataset(tmp / "d", subjects=2, reps=1)
    base, grid, out = _base(tmp, root), _grid(tmp), tmp / "out"
    r = _sweep("--config", base, "--sweep", grid, "--out", out, "--workers", 2, "--no-prepare")
    assert r.returncode == 0, r.stdout + r.stderr
    return {"tmp": tmp, "base": base, "grid": grid, "out": out, "stdout": r.stdout}


def _trials(out):
    return {t["id"]: t for t in json.loads((out / "trials.json").read_text())["trials"]}


@pytest.mark.slow
def test_grid_runs_every_trial_and_sorts_the_leaderboard(swept):
    out = swept["out"]
    trials = _trials(out)
    assert len(trials) == 4 and {t["status"] for t in trials.values()} == {"done"}
    dirs = sorted(p.name for p in (out / "trials").iterdir())
    assert dirs == sorted(trials) and all((out / "trials" / d / "metrics.json").is_file() for d in dirs)
    assert all((out / "trials" / d / "log.txt").is_file() for d in dirs)
    grid = {(t["params"][HID], t["params"][LR]) for t in trials.values()}
    assert grid == {(8, .01), (8, .003), (16, .01), (16, .003)}
    # the swept values reached the model with their types (an int inside the encoder spec, which the saved
    # config shows resolved: every argument of the lstm encoder, defaults included)
    tid = next(k for k, t in trials.items() if t["params"][HID] == 16)
    cfg = yaml.safe_load(next((out / "trials" / tid).glob("lightning_logs/version_*/config.yaml")).read_text())
    assert cfg["model"]["init_args"]["encoder"] == {"name": "lstm", "hidden": 16, "proj": 8, "layers": 1,
                                                    "dropout": 0.0}
    assert cfg["trainer"]["default_root_dir"] == str(out / "trials" / tid)
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert [r["trial"] for r in rows] and len(rows) == 4
    assert HID in rows[0] and LR in rows[0] and "acc_video" in rows[0] and "hm" in rows[0]
    scores = [float(r["acc_frame"]) for r in rows]
    assert scores == sorted(scores, reverse=True)
    best = json.loads((out / "trials" / rows[0]["trial"] / "metrics.json").read_text())
    assert scores[0] == pytest.approx(best["acc_frame"])
    md = (out / "leaderboard.md").read_text()
    assert "| hidden | lr |" in md and rows[0]["trial"] in md
    assert (out / "sweep.yaml").read_text() == swept["grid"].read_text()
    assert (out / "base.yaml").read_text() == swept["base"].read_text()
    assert swept["stdout"].count(": done in ") == 4 and "| rank | trial |" in swept["stdout"]


@pytest.mark.slow
def test_resume_runs_only_the_missing_trial_and_records_failures(swept):
    out = swept["out"]
    before = _trials(out)
    redo = sorted(before)[0]
    (out / "trials" / redo / "metrics.json").unlink()
    # same grid plus an invalid hidden size: its two trials fail, the rest is reused
    grid = _grid(swept["tmp"], hidden=(8, 16, "wide"))
    r = _sweep("--config", swept["base"], "--sweep", grid, "--out", out, "--workers", 2, "--no-prepare")
    assert r.returncode == 1, r.stdout + r.stderr
    after = _trials(out)
    assert len(after) == 6
    for tid, t in before.items():
        if tid != redo:
            assert after[tid]["status"] == "skipped" and after[tid]["started"] == t["started"]
            assert (out / "trials" / tid / "log.txt").read_text().count("=== ") == 1
    assert after[redo]["status"] == "done" and after[redo]["started"] > before[redo]["started"]
    assert (out / "trials" / redo / "log.txt").read_text().count("=== ") == 2
    failed = [t for t in after.values() if t["status"] == "failed"]
    assert len(failed) == 2 and all(t["params"][HID] == "wide" for t in failed)
    assert all(t["error"] and "\n" not in t["error"] for t in failed), failed
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert [r["status"] for r in rows[-2:]] == ["failed", "failed"] and rows[-1]["error"]
    assert "2 of 6 trial(s) failed" in r.stdout
    # a different base config in the same folder is refused
    base2 = _write(swept["tmp"] / "base2.yaml", {**yaml.safe_load(swept["base"].read_text()), "seed_everything": 3})
    r = _sweep("--config", base2, "--sweep", grid, "--out", out)
    assert r.returncode == 2 and r.stderr.strip().startswith("manipred: error:") and "different base" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_wandb_agent_trial_keeps_types(swept, tmp_path, capsys):
    args = tmp_path / "args.json"  # what `wandb agent` writes for ${args_json_file}
    args.write_text(json.dumps({HID: 12, "trainer.max_epochs": 1}))
    assert main(["--config", str(swept["base"]), "--trial", str(args), "--out", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "metrics.json").is_file()
    cfg = yaml.safe_load(next((tmp_path / "t").glob("lightning_logs/version_*/config.yaml")).read_text())
    assert cfg["model"]["init_args"]["encoder"]["hidden"] == 12


@pytest.mark.slow
def test_fit_options_reach_every_trial(tmp_path):
    """fit's dotted options on the sweep's command line reach the trial's fit, over both config files; the same
    folder with other options is refused. Broken on purpose once: trial_command without ``*overrides`` ->
    the trial's command lacked them and this failed."""
    base = _base(tmp_path, make_feature_dataset(tmp_path / "d", subjects=2, reps=1))
    spec = _write(tmp_path / "one.yaml", {"method": "grid", "parameters": {HID: [8]}})
    out = tmp_path / "opts"
    opts = ["--trainer.max_epochs", "2", "--model.init_args.encoder.proj", "4", "--data.fold=s0"]
    r = _sweep("--config", base, "--sweep", spec, "--out", out, *opts)
    assert r.returncode == 0, r.stdout + r.stderr
    (t,) = _trials(out).values()
    assert t["status"] == "done" and t["command"][-3:] == ["--trainer.max_epochs=2",
                                                           "--model.init_args.encoder.proj=4", "--data.fold=s0"]
    cfg = yaml.safe_load(next((out / "trials" / t["id"]).glob("lightning_logs/version_*/config.yaml")).read_text())
    assert cfg["trainer"]["max_epochs"] == 2 and cfg["data"]["fold"] == "s0"
    assert cfg["model"]["init_args"]["encoder"] == {"name": "lstm", "hidden": 8, "proj": 4, "layers": 1,
                                                    "dropout": 0.0}  # typed by fit's parser
    r = _sweep("--config", base, "--sweep", spec, "--out", out, "--trainer.max_epochs", "3")
    assert r.returncode == 2 and "swept before with other fit options" in r.stderr, r.stderr


def test_fit_options_are_split_checked_and_passed(tmp_path, capsys):
    """The sweep's own options and fit's are told apart; a fit option on a swept key is refused; the dry run
    shows them on every trial's command. Broken on purpose once: trial_command without ``*overrides`` -> the
    dry-run assertion failed."""
    own, fit = split_overrides(["--config", "b.yaml", "--trainer.max_epochs", "5", "--workers", "2",
                                "--model.init_args.encoder.hidden=32", "--seed_everything", "3", "--dry-run"])
    assert own == ["--config", "b.yaml", "--workers", "2", "--dry-run"]
    assert fit == ["--trainer.max_epochs=5", "--model.init_args.encoder.hidden=32", "--seed_everything=3"]
    with pytest.raises(ConfigError, match="needs a value"):
        split_overrides(["--data.fold", "--dry-run"])
    for bad, msg in ((f"--{HID}=4", f"{HID} is swept"), ("--model.init_args.encoder={}", f"{HID} is swept"),
                     ("--trainer.default_root_dir=x", "run directory")):
        with pytest.raises(ConfigError, match=msg):
            check_overrides([bad], [HID, LR])
    base = _base(tmp_path, tmp_path / "no-data")
    spec = _write(tmp_path / "g.yaml", {"method": "grid", "parameters": {HID: [8, 16]}})
    assert main(["--config", str(base), "--sweep", str(spec), "--out", str(tmp_path / "o"), "--dry-run",
                 "--trainer.max_epochs", "3", "--data.fold", "s1"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert len(lines) == 2 and all(ln.endswith("--trainer.max_epochs=3 --data.fold=s1") for ln in lines), lines
    with pytest.raises(ConfigError, match="is swept"):
        main(["--config", str(base), "--sweep", str(spec), "--dry-run", f"--{HID}", "4"])
    w = to_wandb_spec(load_spec(spec), "b.yaml", overrides=["--trainer.max_epochs=3"])
    assert w["command"][-1] == "--trainer.max_epochs=3"


def test_random_search_is_reproducible(tmp_path):
    raw = {"method": "random", "n_trials": 6, "seed": 7, "parameters": {
        LR: {"distribution": "log_uniform", "min": 1e-4, "max": 1e-2},
        "model.init_args.encoder.proj": {"distribution": "int_uniform", "min": 4, "max": 64},
        "trainer.gradient_clip_val": {"distribution": "uniform", "min": 0.0, "max": 1.0},
        HID: {"values": [8, 16]}, "trainer.max_epochs": 1}}
    a, b = expand(parse_spec(raw)), expand(parse_spec(raw))
    assert a == b and len(a) == 6
    assert all(1e-4 <= t[LR] <= 1e-2 and 4 <= t["model.init_args.encoder.proj"] <= 64 for t in a)
    assert all(isinstance(t["model.init_args.encoder.proj"], int) and t[HID] in (8, 16) for t in a)
    assert expand(parse_spec({**raw, "seed": 8})) != a
    assert expand(parse_spec({**raw, "n_trials": 9}))[:6] == a  # more trials keep the earlier draws
    shown = short_names([LR, "model.init_args.encoder.proj", "trainer.gradient_clip_val", HID])
    assert shown[LR] == "lr" and shown[HID] == "hidden"
    ids = [trial_id(t, shown) for t in a]
    assert len(set(ids)) == 6 and ids == [trial_id(t, shown) for t in b]
    # the dry run lists the same trials and writes nothing
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    base, spec = _base(tmp_path, root), _write(tmp_path / "rand.yaml", raw)
    r = _sweep("--config", base, "--sweep", spec, "--out", tmp_path / "out", "--dry-run")
    assert r.returncode == 0, r.stderr
    assert all(i in r.stdout for i in ids) and not (tmp_path / "out").exists()


@pytest.mark.parametrize("raw, msg", [
    ({"method": "grid", "parameters": {HID: [8]}, "trials": 3}, "unknown key(s) ['trials']"),
    ({"method": "bayes", "parameters": {HID: [8]}}, "method must be one of grid, random"),
    ({"method": "random", "parameters": {HID: [8]}}, "needs n_trials"),
    ({"method": "grid", "parameters": {HID: {"distribution": "uniform", "min": 1, "max": 2}}},
     "grid search needs a list"),
    ({"method": "random", "n_trials": 2, "parameters": {LR: {"distribution": "normal", "min": 1, "max": 2}}},
     "unknown distribution 'normal'"),
    ({"method": "random", "n_trials": 2, "parameters": {LR: {"distribution": "uniform", "lo": 1}}},
     "unknown key(s) ['lo']"),
    ({"method": "grid", "parameters": {"modle.init_args.x": [1]}}, "'modle' is not a config section"),
    ({"method": "grid", "parameters": {}}, "parameters must be a non-empty mapping"),
    ({"method": "grid", "metric": {"name": "hm", "goal": "up"}, "parameters": {HID: [8]}}, "metric.goal must be"),
])
def test_bad_spec_is_one_config_error(raw, msg):
    with pytest.raises(ConfigError) as e:
        parse_spec(raw, "s.yaml")
    text = str(e.value)
    assert text.startswith("s.yaml: ") and msg in text and "\n" not in text, text


@pytest.mark.slow
def test_bad_spec_on_the_command_line(tmp_path):
    spec = _write(tmp_path / "bad.yaml", {"method": "grid", "paramters": {HID: [8]}})
    base = _write(tmp_path / "base.yaml", {"trainer": {"max_epochs": 1}})
    r = _sweep("--config", base, "--sweep", spec, "--out", tmp_path / "out")
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "unknown key(s) ['paramters']" in err[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_wandb_conversion(tmp_path, capsys):
    raw = {"name": "q", "method": "random", "n_trials": 4, "metric": {"name": "force_mae"}, "parameters": {
        HID: [32, 64], LR: {"distribution": "log_uniform", "min": 1e-4, "max": 1e-2},
        "model.init_args.encoder.proj": {"distribution": "int_uniform", "min": 8, "max": 64},
        "trainer.max_epochs": 5}}
    w = to_wandb_spec(raw, "configs/quickstart.yaml")
    assert w["method"] == "random" and w["metric"] == {"name": "force_mae", "goal": "minimize"}
    assert w["program"] and w["name"] == "q"
    assert w["parameters"] == {HID: {"values": [32, 64]},
                               LR: {"distribution": "log_uniform_values", "min": 1e-4, "max": 1e-2},
                               "model.init_args.encoder.proj": {"distribution": "int_uniform", "min": 8, "max": 64},
                               "trainer.max_epochs": {"value": 5}}
    assert w["command"][:4] == ["${env}", "${interpreter}", "-m", "manipred.apps.cli"]
    assert w["command"][4:] == ["sweep", "--config", "configs/quickstart.yaml", "--trial", "${args_json_file}"]
    direct = to_wandb_spec(raw, "configs/quickstart.yaml", direct=True)["command"]
    assert direct[4:] == ["fit", "--config", "configs/quickstart.yaml", "${args}"]
    # the CLI prints the same YAML; the shipped examples convert and expand
    for name, n in (("quickstart_grid", 4), ("quickstart_random", 8)):
        path = REPO / "configs" / "sweeps" / f"{name}.yaml"
        assert len(expand(load_spec(path))) == n
        assert main(["--to-wandb", str(path), "--config", "configs/quickstart.yaml"]) == 0
        assert yaml.safe_load(capsys.readouterr().out) == to_wandb_spec(load_spec(path), "configs/quickstart.yaml")
    with pytest.raises(ConfigError, match="needs --config"):
        main(["--to-wandb", str(REPO / "configs" / "sweeps" / "quickstart_grid.yaml")])
