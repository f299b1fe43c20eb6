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
