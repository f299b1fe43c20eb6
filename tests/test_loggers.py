"""Loggers: CSV always, W&B offline by default with the resolved config logged once and metrics under
the metrics.json names; no network."""
import csv
import json

import yaml

from manipred.cli import main


def test_fit_logs_csv_and_offline_wandb(tmp_path, feature_dataset, monkeypatch):
    monkeypatch.delenv("MANIPRED_WANDB", raising=False)
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = {"trainer": {"max_epochs": 2, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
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
    record = next(offline[0].glob("*.wandb")).read_bytes()  # offline runs keep config and metrics here
    assert b"default_root_dir" in record and b"class_path: manipred.models.module.ManipulationModule" in record
    import time
    for _ in range(50):
        if b"acc_video" in next(offline[0].glob("*.wandb")).read_bytes():
            break
        time.sleep(0.2)
    assert b"acc_video" in next(offline[0].glob("*.wandb")).read_bytes()


def test_ddp_two_cpu_processes_aggregate_metrics_and_log_once(tmp_path, feature_dataset):
    """2 processes (gloo): metrics cover every held-out sequence, not one rank's share; one logger run."""
    import os
    import subprocess
    import sys

    from manipred.data.manifest import load_dataset

    cfg = {"trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu",
                       "strategy": "ddp", "devices": 2},
           "data": {"dataset": {"name": "manifest", "root": str(feature_dataset)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    env.pop("MANIPRED_WANDB", None)
    out = subprocess.run([sys.executable, "-m", "manipred.cli", "fit", "--config", str(tmp_path / "cfg.yaml")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "MEMBER: 2/2" in out.stderr + out.stdout
    run = tmp_path / "run"
    m = json.loads((run / "metrics.json").read_text())
    held_out = [r for r in load_dataset(feature_dataset).records if r.subject == "s2"]
    assert m["n_sequences"] == len(held_out) == 18
    assert len(list(run.glob("lightning_logs/version_*"))) == 1
    assert len(list((run / "wandb").glob("offline-run-*"))) == 1
