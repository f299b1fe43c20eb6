"""End-to-end runs of the real CLI on tiny feature-only data (no video), plus its error behaviour."""
import json
import subprocess
import sys

import pytest
import yaml

from manipred.apps.cli import main
from tests.conftest import REPO


def _cfg(tmp_path, root, encoder=None, plots=False, **model):
    cfg = {"plots": plots, "trainer": {"max_epochs": 3, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": encoder or {"name": "lstm", "hidden": 8, "proj": 8}, **model}}}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.slow
def test_fit_writes_metrics_report_plots_and_checkpoint(tmp_path, feature_dataset, capsys):
    cfg = _cfg(tmp_path, feature_dataset, plots=True)
    assert main(["fit", "--config", str(cfg)]) == 0
    run = tmp_path / "run"
    m = json.loads((run / "metrics.json").read_text())
    assert 0 <= m["acc_frame"] <= 1 and 0 <= m["acc_video"] <= 1
    assert (run / "report.md").is_file() and (run / "model.ckpt").is_file()
    assert any(p.suffix == ".png" for p in (run / "plots").iterdir())
    assert "`plots/decision_curve.png`" in (run / "report.md").read_text()
    assert "acc_frame=" in capsys.readouterr().out
    # Lightning's validation loop scores the held-out fold with the checkpoint
    assert main(["validate", "--config", str(cfg), "--ckpt_path", str(run / "model.ckpt")]) == 0
    assert "val/acc_frame" in capsys.readouterr().out
    # the checkpoint reloads for test through the same CLI
    assert main(["test", "--config", str(cfg), "--ckpt_path", str(run / "model.ckpt")]) == 0
    m2 = json.loads((run / "metrics.json").read_text())
    assert m2["acc_frame"] == pytest.approx(m["acc_frame"])
    # --plots false: results as always, and no figure left from the run before
    (run / "metrics.json").unlink()
    assert main(["test", "--config", str(cfg), "--ckpt_path", str(run / "model.ckpt"), "--plots", "false"]) == 0
    assert json.loads((run / "metrics.json").read_text())["acc_frame"] == pytest.approx(m["acc_frame"])
    assert not any(p.suffix == ".png" for p in (run / "plots").iterdir())
    assert "plots/" not in (run / "report.md").read_text()  # it points at no figure


def test_print_config_is_complete(tmp_path, feature_dataset, capsys):
    cfg = _cfg(tmp_path, feature_dataset)
    with pytest.raises(SystemExit):
        main(["fit", "--config", str(cfg), "--print_config"])
    out = yaml.safe_load(capsys.readouterr().out)
    assert {"trainer", "model", "data", "seed_everything"} <= set(out)
    assert out["model"]["init_args"]["encoder"]["name"] == "lstm"
    assert out["data"]["batch_size"] == 4


def test_misspelled_component_is_one_line(tmp_path, feature_dataset, capsys):
    cfg = _cfg(tmp_path, feature_dataset)
    cfg.write_text(cfg.read_text().replace("name: lstm", "name: lstn"))
    assert main(["fit", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the message names the config field first (model.init_args.encoder), then the registry's suggestion
    assert err[-1].startswith("manipred: error: model.init_args.encoder: unknown encoder 'lstn'; did you mean 'lstm'")
    assert not any("Traceback" in line for line in err), err


@pytest.mark.slow
def test_plugin_from_folder_trains(tmp_path, feature_dataset):
    cfg = _cfg(tmp_path, feature_dataset, encoder={"name": "running_mean", "hidden": 8})
    assert main(["fit", "--config", str(cfg), "--plugins", str(REPO / "plugins")]) == 0
    assert (tmp_path / "run" / "metrics.json").is_file()


@pytest.mark.slow
def test_list_and_validate_subprocess(feature_dataset):
    run = lambda *a: subprocess.run([sys.executable, "-m", "manipred.apps.cli", *a], capture_output=True, text=True)  # noqa
    out = run("list", "backbone")
    assert out.returncode == 0 and "hog" in out.stdout and "efficientnet_lite0" in out.stdout
    ok = run("validate", str(feature_dataset))
    assert ok.returncode == 0 and "OK" in ok.stdout
    (feature_dataset / "dataset.json").write_text("{broken")
    bad = run("validate", str(feature_dataset))
    assert bad.returncode == 1 and "dataset.json: not valid JSON" in bad.stderr
    unknown = run("fti")
    assert unknown.returncode == 2 and "did you mean 'fit'" in unknown.stderr


@pytest.mark.slow
def test_crossval_two_folds_resumes(tmp_path, capsys):
    from tests.conftest import make_feature_dataset

    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=2)
    cfg = _cfg(tmp_path, root)
    out = tmp_path / "cv"
    assert main(["crossval", "--config", str(cfg), "--out", str(out)]) == 0
    agg = json.loads((out / "metrics.json").read_text())
    folds = agg["folds"]
    assert set(folds) == {"subject=s0", "subject=s1"}
    mean = sum(f["acc_frame"] for f in folds.values()) / 2
    assert agg["acc_frame"] == pytest.approx(mean)
    assert (out / "report.md").is_file() and (out / "predictions.npz").is_file()
    assert not list(out.rglob("*.png"))  # plots: false reaches every fold and the aggregate
    capsys.readouterr()
    assert main(["crossval", "--config", str(cfg), "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("done before, skipped") == 2


@pytest.mark.slow
def test_report_puts_runs_side_by_side(tmp_path, feature_dataset, capsys):
    for name in ("a", "b"):
        cfg = _cfg(tmp_path / name, feature_dataset) if (tmp_path / name).mkdir() is None else None
        assert main(["fit", "--config", str(cfg)]) == 0
    capsys.readouterr()
    out = tmp_path / "cmp.md"
    png = tmp_path / "cmp.png"
    assert main(["report", f"LSTM-A={tmp_path / 'a' / 'run'}", f"LSTM-B={tmp_path / 'b' / 'run'}", "--out", str(out),
                 "--plot", str(png)]) == 0
    text = out.read_text()
    assert "LSTM-A" in text and "LSTM-B" in text and "cup/drink" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "metrics.json: missing" in capsys.readouterr().err


@pytest.mark.slow
def test_same_config_and_seed_give_identical_metrics(tmp_path, feature_dataset):
    texts = []
    for name in ("one", "two"):
        (tmp_path / name).mkdir()
        cfg = _cfg(tmp_path / name, feature_dataset, heads={"action": "action", "force": "force"})
        assert main(["fit", "--config", str(cfg)]) == 0
        texts.append((tmp_path / name / "run" / "metrics.json").read_text())
    assert texts[0] == texts[1]
