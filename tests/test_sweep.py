"""manipred sweep on Optuna: two workers sharing one SQLite study (distinct trials, the total respected, one
leaderboard), the checks before any trial, seeded draws, spec errors and the W&B conversion (pruning:
test_sweep_pruning.py). The shared study is run once per module and reused."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import optuna
import pytest
import yaml

from manipred.core.errors import ConfigError
from manipred.training.sweep import main
from manipred.training.sweep.spec import load_spec, parse_spec
from manipred.training.sweep.trial import check_overrides, short_names, split_overrides, trial_id
from manipred.training.sweep.wandb_bridge import to_wandb_spec
from manipred.training.sweep.study import make_sampler, suggest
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
    return subprocess.run([sys.executable, "-m", "manipred.apps.cli", "sweep", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=240)


def _popen(*args):
    return subprocess.Popen([sys.executable, "-m", "manipred.apps.cli", "sweep", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """Two `manipred sweep` processes started together on one storage, each with its own folder (as on two
    machines), with fit options for every trial."""
    tmp = tmp_path_factory.mktemp("sweep")
    root = make_feature_dataset(tmp / "d", subjects=2, reps=1)
    base = _base(tmp, root)
    spec = _write(tmp / "shared.yaml", {
        "name": "shared", "method": "random", "n_trials": 3, "metric": {"name": "acc_frame", "goal": "maximize"},
        "parameters": {LR: {"distribution": "log_uniform", "min": 1e-3, "max": 1e-1}, HID: [8, 16]}})
    storage = f"sqlite:///{tmp / 'study.db'}"
    opts = ["--trainer.max_epochs", "2", "--data.fold=s0"]
    procs = [_popen("--config", base, "--sweep", spec, "--out", tmp / f"out_{w}", "--storage", storage, *opts)
             for w in "ab"]
    results = [(p.wait(timeout=900), *p.communicate()) for p in procs]
    for rc, out, err in results:
        assert rc == 0, out + err
    return {"tmp": tmp, "base": base, "spec": spec, "storage": storage, "outs": [tmp / "out_a", tmp / "out_b"],
            "stdout": [r[1] for r in results]}


def _trials(out):
    return {t["id"]: t for t in json.loads((out / "trials.json").read_text())["trials"]}


@pytest.mark.slow
def test_two_workers_share_one_study(swept):
    """Broken on purpose once: next_trial without the n_trials check -> each worker ran trials until its own
    count reached 3 (6 trials in the study) and this failed."""
    a, b = (_trials(o) for o in swept["outs"])
    assert a.keys() == b.keys() and len(a) == 3  # each worker's trials.json lists the whole study
    assert sorted(t["number"] for t in a.values()) == [0, 1, 2]
    # the worker that ended last saw every trial done; the other one, perhaps the last still running
    assert {t["status"] for t in a.values()} | {t["status"] for t in b.values()} <= {"done", "running"}
    assert {"done"} in ({t["status"] for t in a.values()}, {t["status"] for t in b.values()})
    ran = {o.name: sorted(p.name for p in (o / "trials").iterdir()) for o in swept["outs"]}
    assert sorted(ran["out_a"] + ran["out_b"]) == sorted(a)  # every trial ran once, in one worker's folder
    assert len({json.dumps(t["params"], sort_keys=True) for t in a.values()}) == 3
    study = optuna.load_study(study_name="shared", storage=swept["storage"])
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 3
    for o in swept["outs"]:
        rows = list(csv.DictReader(open(o / "leaderboard.csv")))
        assert sorted(r["trial"] for r in rows) == sorted(a)
        scores = [float(r["acc_frame"]) for r in rows if r["status"] == "done"]
        assert scores == sorted(scores, reverse=True)
    # the options reached every trial's fit over both config files; the values kept their types
    t = next(iter(a.values()))
    tdir = next(o / "trials" / t["id"] for o in swept["outs"] if (o / "trials" / t["id"]).is_dir())
    assert t["command"][-2:] == ["--trainer.max_epochs=2", "--data.fold=s0"]
    cfg = yaml.safe_load(next(tdir.glob("lightning_logs/version_*/config.yaml")).read_text())
    assert cfg["trainer"]["max_epochs"] == 2 and cfg["data"]["fold"] == "s0"
    assert cfg["model"]["init_args"]["encoder"] == {"name": "lstm", "hidden": t["params"][HID], "proj": 8,
                                                    "layers": 1, "dropout": 0.0}
    # a rerun finds the study complete and runs nothing; other fit options in the same folder are refused
    r = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "sweep", "--config", str(swept["base"]), "--sweep",
                        str(swept["spec"]), "--out", str(swept["outs"][0]), "--storage", swept["storage"],
                        "--trainer.max_epochs", "2", "--data.fold=s0"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and "3 finished before" in r.stdout and ": done in" not in r.stdout, r.stdout + r.stderr
    assert {t["status"] for t in _trials(swept["outs"][0]).values()} == {"done"}
    with pytest.raises(ConfigError, match="swept before with other fit options"):
        main(["--config", str(swept["base"]), "--sweep", str(swept["spec"]), "--out", str(swept["outs"][0]),
              "--storage", swept["storage"], "--trainer.max_epochs", "3"])


@pytest.mark.slow
def test_wandb_agent_trial_keeps_types(swept, tmp_path, capsys):
    args = tmp_path / "args.json"  # what `wandb agent` writes for ${args_json_file}
    args.write_text(json.dumps({HID: 12, "trainer.max_epochs": 1}))
    assert main(["--config", str(swept["base"]), "--trial", str(args), "--out", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "metrics.json").is_file()
    cfg = yaml.safe_load(next((tmp_path / "t").glob("lightning_logs/version_*/config.yaml")).read_text())
    assert cfg["model"]["init_args"]["encoder"]["hidden"] == 12


def test_a_misspelled_parameter_stops_the_sweep_before_any_trial(tmp_path):
    """Every value of every parameter goes through fit's parser first. Broken on purpose once: run_sweep
    without check_trials -> the dry run listed the sweep as fine and this failed."""
    base = _base(tmp_path, make_feature_dataset(tmp_path / "d", subjects=2, reps=1))
    spec = _write(tmp_path / "bad.yaml", {"method": "grid", "parameters": {
        LR: [0.01], "model.init_args.encoder.hiden": [1, 2]}})
    out = tmp_path / "out"
    for extra in (["--dry-run"], []):
        with pytest.raises(ConfigError) as e:
            main(["--config", str(base), "--sweep", str(spec), "--out", str(out), *extra])
        msg = str(e.value)
        assert "\n" not in msg and "parameters.model.init_args.encoder.hiden = 1" in msg and "'hiden'" in msg, msg
        assert not out.exists()
    # a bad value of a later parameter is named too (the first set passes)
    spec = _write(tmp_path / "bad2.yaml", {"method": "grid", "parameters": {HID: [8, "wide"]}})
    with pytest.raises(ConfigError, match=f"parameters.{HID} = 'wide'"):
        main(["--config", str(base), "--sweep", str(spec), "--out", str(out), "--dry-run"])
    r = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "sweep", "--config", str(base), "--sweep", str(spec),
                        "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and f"parameters.{HID} = 'wide'" in err[0], r.stderr
    assert not out.exists()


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
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("each trial runs:")]
    assert len(lines) == 1 and lines[0].endswith("--trainer.max_epochs=3 --data.fold=s1"), lines
    with pytest.raises(ConfigError, match="is swept"):
        main(["--config", str(base), "--sweep", str(spec), "--dry-run", f"--{HID}", "4"])
    w = to_wandb_spec(load_spec(spec), "b.yaml", overrides=["--trainer.max_epochs=3"])
    assert w["command"][-1] == "--trainer.max_epochs=3"


def _draws(raw, n, order=None):
    """Trial values of a fresh in-memory study; ``order`` = trial numbers in the order they are suggested
    (as when several workers ask at once and draw in another order)."""
    spec = parse_spec(raw)
    study = optuna.create_study(sampler=make_sampler(spec), direction="maximize")
    trials = [study.ask() for _ in range(n)]
    out = {t.number: suggest(t, spec) for t in (trials if order is None else [trials[i] for i in order])}
    return [out[i] for i in range(n)]


@pytest.mark.parametrize("method", ["random", "tpe"])
def test_draws_depend_on_seed_and_trial_number_only(method):
    """Broken on purpose once: make_sampler without PerTrialSeed (one seeded sampler per process) -> the
    interleaved order drew other values and this failed."""
    raw = {"method": method, "n_trials": 6, "seed": 7, "parameters": {
        LR: {"distribution": "log_uniform", "min": 1e-4, "max": 1e-2},
        "model.init_args.encoder.proj": {"distribution": "int_uniform", "min": 4, "max": 64},
        "trainer.gradient_clip_val": {"distribution": "uniform", "min": 0.0, "max": 1.0},
        HID: {"values": [8, 16]}, "model.init_args.encoder.dropout": {"values": [[0.1], {"p": 0.2}]},
        "trainer.max_epochs": 1}}
    a = _draws(raw, 6)
    assert a == _draws(raw, 6) == _draws(raw, 6, order=[5, 2, 0, 4, 1, 3])
    assert all(1e-4 <= t[LR] <= 1e-2 and 4 <= t["model.init_args.encoder.proj"] <= 64 for t in a)
    assert all(isinstance(t["model.init_args.encoder.proj"], int) and t[HID] in (8, 16) for t in a)
    assert all(t["model.init_args.encoder.dropout"] in ([0.1], {"p": 0.2}) and t["trainer.max_epochs"] == 1
               for t in a)
    assert len({t[LR] for t in a}) == 6  # workers never replay each other's draws
    assert _draws({**raw, "seed": 8}, 6) != a
    assert _draws({**raw, "n_trials": 9}, 9)[:6] == a  # more trials keep the earlier draws
    shown = short_names([LR, "model.init_args.encoder.proj", "trainer.gradient_clip_val", HID])
    assert shown[LR] == "lr" and shown[HID] == "hidden"
    ids = [trial_id(t, shown, i) for i, t in enumerate(a)]
    assert len(set(ids)) == 6 and ids[2].startswith("002-")


def test_grid_trial_n_is_grid_point_n():
    raw = {"method": "grid", "parameters": {HID: [8, 16], LR: [0.01, 0.003], "trainer.max_epochs": 1}}
    assert parse_spec(raw).n_trials == 4
    pts = _draws(raw, 4)
    assert sorted((p[HID], p[LR]) for p in pts) == [(8, 0.003), (8, 0.01), (16, 0.003), (16, 0.01)]
    assert _draws(raw, 4, order=[3, 1, 2, 0]) == pts
    with pytest.raises(ConfigError, match="more than the grid's 4"):
        parse_spec({**raw, "n_trials": 5})


@pytest.mark.parametrize("raw, msg", [
    ({"method": "grid", "parameters": {HID: [8]}, "trials": 3}, "unknown key(s) ['trials']"),
    ({"method": "bayes", "parameters": {HID: [8]}}, "method must be one of grid, random, tpe"),
    ({"method": "random", "parameters": {HID: [8]}}, "n_trials must be an integer >= 1 (method: random"),
    ({"method": "tpe", "n_trials": 0, "parameters": {HID: [8]}}, "n_trials must be an integer >= 1"),
    ({"method": "tpe", "n_trials": 2, "pruner": "hyperband", "parameters": {HID: [8]}}, "pruner.name must be"),
    ({"method": "tpe", "n_trials": 2, "pruner": {"patience": 2}, "parameters": {HID: [8]}},
     "pruner: unknown key(s) ['patience']"),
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
    assert to_wandb_spec({**raw, "method": "tpe"})["method"] == "bayes"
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
    for name, n in (("quickstart_grid", 4), ("quickstart_random", 8), ("quickstart_tpe", 16)):
        path = REPO / "configs" / "sweeps" / f"{name}.yaml"
        assert load_spec(path).n_trials == n
        assert main(["--to-wandb", str(path), "--config", "configs/quickstart.yaml"]) == 0
        assert yaml.safe_load(capsys.readouterr().out) == to_wandb_spec(load_spec(path), "configs/quickstart.yaml")
    with pytest.raises(ConfigError, match="needs --config"):
        main(["--to-wandb", str(REPO / "configs" / "sweeps" / "quickstart_grid.yaml")])
