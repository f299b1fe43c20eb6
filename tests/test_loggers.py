"""Loggers: CSV always, W&B offline by default with the resolved config logged once and metrics under
the metrics.json names; no network."""
import csv
import json

import pytest
import yaml

from manipred.apps.cli import main


@pytest.mark.slow
def test_fit_logs_csv_and_offline_wandb(tmp_path, feature_dataset, monkeypatch):
    monkeypatch.delenv("MANIPRED_WANDB", raising=False)
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = {"plots": False, "trainer": {"max_epochs": 2, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(feature_dataset)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    run = tmp_path / "run"
    metrics = json.loads((run / "metrics.json").read_text())
    rows = list(csv.DictReader(open(next(run.glob("lightning_logs/version_*/metrics.csv")))))
    logged = [r for r in rows if r.get("acc_video")]
    assert logged and float(logged[-1]["acc_video"]) == metrics["acc_video"]
    train = [r for r in rows if r.get("train/loss")]  # epoch means, one row per epoch (not per step)
    assert [int(r["epoch"]) for r in train] == [0, 1]
    assert all(float(r["train/loss"]) > 0 and 0 <= float(r["train/acc_frame"]) <= 1 for r in train)
    assert all(float(r["train/loss_action"]) == float(r["train/loss"]) for r in train)  # one head, weight 1
    offline = list((run / "wandb").glob("offline-run-*"))
    assert len(offline) == 1, "exactly one W&B run, offline"
    record = next(offline[0].glob("*.wandb"))  # offline runs keep config and metrics here, written asynchronously
    for needle in (b"default_root_dir", b"class_path: manipred.models.module.ManipulationModule", b"acc_video"):
        assert _wait_for(needle, record), needle


@pytest.mark.slow
def test_ddp_two_cpu_processes_aggregate_metrics_and_log_once(tmp_path, feature_dataset):
    """2 processes (gloo): metrics cover every held-out sequence, not one rank's share; one logger run."""
    import os
    import subprocess
    import sys

    from manipred.data.manifest import load_dataset

    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu",
                       "strategy": "ddp", "devices": 2},
           "data": {"dataset": {"name": "manifest", "root": str(feature_dataset)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    env.pop("MANIPRED_WANDB", None)
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config", str(tmp_path / "cfg.yaml")],
                         capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "MEMBER: 2/2" in out.stderr + out.stdout
    run = tmp_path / "run"
    m = json.loads((run / "metrics.json").read_text())
    held_out = [r for r in load_dataset(feature_dataset).records if r.subject == "s2"]
    assert m["n_sequences"] == len(held_out) == 18
    assert len(list(run.glob("lightning_logs/version_*"))) == 1
    assert len(list((run / "wandb").glob("offline-run-*"))) == 1


def _cfg(tmp_path, feature_dataset, run="run"):
    cfg = {"plots": False, "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / run), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(feature_dataset)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    p = tmp_path / f"{run}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


@pytest.mark.slow
def test_wandb_agent_trial_logs_online_into_the_agents_run(tmp_path, feature_dataset, monkeypatch):
    """A fake ``wandb agent`` environment (WANDB_SWEEP_ID, WANDB_RUN_ID, WANDB_NAME; no WANDB_MODE): the
    trial's wandb.init asks for mode online and the agent's run id, and the final metric is logged into that
    run. wandb.init is wrapped so the run is written offline (no network here). Broken once by letting
    ``wandb_mode`` default to offline regardless of WANDB_SWEEP_ID (the old code): mode was 'offline'."""
    import wandb

    from manipred.training.sweep.wandb_bridge import run_trial

    for k in ("MANIPRED_WANDB", "WANDB_MODE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("WANDB_SWEEP_ID", "fakesweep")
    monkeypatch.setenv("WANDB_RUN_ID", "agentrun1")
    monkeypatch.setenv("WANDB_NAME", "agent-trial")
    calls, real_init = [], wandb.init

    def fake_init(**kw):
        calls.append(dict(kw))
        return real_init(**{**kw, "mode": "offline"})

    monkeypatch.setattr(wandb, "init", fake_init)
    args = tmp_path / "args.json"
    args.write_text(json.dumps({"trainer.max_epochs": 1}))
    assert run_trial(_cfg(tmp_path, feature_dataset, "base"), args, out=tmp_path / "t") == 0
    assert len(calls) == 1 and calls[0]["mode"] == "online" and calls[0]["id"] == "agentrun1"
    assert calls[0]["name"] == "agent-trial" and "anonymous" not in calls[0]
    runs = list((tmp_path / "t" / "wandb").glob("offline-run-*-agentrun1"))
    assert len(runs) == 1
    assert _wait_for(b"acc_video", next(runs[0].glob("*.wandb")))


def _wait_for(needle: bytes, path, tries: int = 100) -> bool:
    """W&B's service writes the run file asynchronously: wait (up to ~20 s) for ``needle`` to appear."""
    import time

    for _ in range(tries):
        if needle in path.read_bytes():
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
def test_first_fit_output_is_short_and_wandb_files_are_written(tmp_path, feature_dataset):
    """A fit on a non-terminal with W&B on (offline, the default) prints a few lines: no W&B banner, run
    history or summary, no 'anonymous' or 'git root' warning, no Lightning 'weights_only' note; one line says
    how to upload the W&B run, whose files exist, and the result line is last. Broken once by going back to
    Lightning's WandbLogger in default_logger_specs: 39 lines, with 'anonymous' and 'git root' among them."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith(("WANDB_", "MANIPRED_WANDB"))}
    out = subprocess.run([sys.executable, "-m", "manipred.apps.cli", "fit", "--config",
                          str(_cfg(tmp_path, feature_dataset))], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = (out.stdout + out.stderr).strip().splitlines()
    assert len(lines) <= 6, lines  # + the engine line (training: N models in lockstep ...)
    text = "\n".join(lines)
    for noise in ("anonymous", "git root", "weights_only", "Run history", "Run summary", "wandb:"):
        assert noise not in text, (noise, lines)
    sync = [ln for ln in lines if "wandb sync" in ln]
    assert len(sync) == 1
    folder = tmp_path / sync[0].split("wandb sync ")[1].strip()
    assert folder.name.startswith("offline-run-") and list(folder.glob("*.wandb"))
    assert out.stdout.strip().splitlines()[-1].startswith("acc_frame=")


def test_export_without_onnx_names_the_extra(tmp_path, monkeypatch, capsys):
    """Without the onnx package, one line naming the extra (not an ImportError traceback). Broken once by
    removing require_onnx() from export_onnx: the CLI failed later with a traceback."""
    import sys

    monkeypatch.setitem(sys.modules, "onnx", None)  # import onnx -> ImportError, find_spec -> None
    ckpt = tmp_path / "model.ckpt"
    ckpt.write_bytes(b"not read")
    assert main(["export", "--ckpt", str(ckpt), "--out", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manipred[onnx]" in err[0], err


def _capturing_init(monkeypatch):
    """wandb.init wrapped: its keyword arguments and every dict logged to the run go to the returned lists; the
    run itself is written offline (no network here)."""
    import wandb

    calls, logged, real_init = [], [], wandb.init

    def fake_init(**kw):
        calls.append(dict(kw))
        run = real_init(**{**kw, "mode": "offline"})
        real_log = run.log
        run.log = lambda data, *a, **k: (logged.append((kw.get("name"), dict(data))), real_log(data, *a, **k))[1]
        return run

    monkeypatch.setattr(wandb, "init", fake_init)
    return calls, logged


@pytest.mark.slow
def test_crossval_under_wandb_agent_logs_the_mean_over_folds_into_the_agents_run(tmp_path, feature_dataset,
                                                                                 monkeypatch):
    """A crossval trial of a (fake) ``wandb agent``: one W&B run, the agent's, and its acc_video is the crossval's
    mean over the folds (metrics.json), with each fold's under folds/NAME/; the folds log to CSV only. Broken
    on purpose: letting the folds log into the agent's run (the old code) gives 3 + 1 inits, and the run's
    last acc_video is whichever fold finished last."""
    from manipred.training.sweep.wandb_bridge import run_trial

    for k in ("MANIPRED_WANDB", "WANDB_MODE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("WANDB_SWEEP_ID", "fakesweep")
    monkeypatch.setenv("WANDB_RUN_ID", "agentrun2")
    monkeypatch.setenv("WANDB_NAME", "agent-trial")
    calls, logged = _capturing_init(monkeypatch)
    args = tmp_path / "args.json"
    args.write_text(json.dumps({"trainer.max_epochs": 1}))
    out = tmp_path / "t"
    assert run_trial(_cfg(tmp_path, feature_dataset, "base"), args, out=out, crossval=True) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert len(m["folds"]) == 3
    assert [(c.get("id"), c["mode"], c.get("job_type")) for c in calls] == [("agentrun2", "online", "crossval")]
    [(_, values)] = logged
    assert values["acc_video"] == pytest.approx(m["acc_video"])
    for fold, scalars in m["folds"].items():
        assert values[f"folds/{fold}/acc_video"] == pytest.approx(scalars["acc_video"])
    assert not list(out.glob("folds/*/wandb")), "a fold logged to W&B under the agent"
    assert all(list(f.glob("lightning_logs/version_*/metrics.csv")) for f in out.glob("folds/*"))
    assert _wait_for(b"acc_video", next(next((out / "wandb").glob("offline-run-*-agentrun2")).glob("*.wandb")))


@pytest.mark.slow
def test_crossval_is_one_wandb_group_with_the_mean_in_its_own_run(tmp_path, feature_dataset, monkeypatch):
    """Outside an agent (W&B offline, the default): a run per fold, named after it, and a ``crossval`` run with
    the mean over the folds, all in the group named after the crossval's directory. Broken on purpose: not
    logging the aggregate (the old code) leaves no crossval run."""
    for k in ("MANIPRED_WANDB", "WANDB_MODE", "WANDB_SWEEP_ID", "WANDB_RUN_ID", "WANDB_NAME"):
        monkeypatch.delenv(k, raising=False)
    calls, logged = _capturing_init(monkeypatch)
    monkeypatch.chdir(tmp_path)
    assert main(["crossval", "--config", str(_cfg(tmp_path, feature_dataset)), "--out", "cv"]) == 0
    m = json.loads((tmp_path / "cv" / "metrics.json").read_text())
    from manipred.core.io import safe_filename

    assert [(c["name"], c["group"]) for c in calls] == [*((safe_filename(f), "cv") for f in m["folds"]),
                                                        ("crossval", "cv")]
    assert calls[-1]["job_type"] == "crossval" and calls[-1]["mode"] == "offline"
    assert logged[-1][0] == "crossval" and logged[-1][1]["acc_video"] == pytest.approx(m["acc_video"])
    assert len(list((tmp_path / "cv" / "wandb").glob("offline-run-*"))) == 1
    assert all(len(list(f.glob("wandb/offline-run-*"))) == 1 for f in (tmp_path / "cv" / "folds").iterdir())
