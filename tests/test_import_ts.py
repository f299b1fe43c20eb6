"""``manipred import ts``: a UCR/UEA .ts pair becomes a features-only dataset that fits with
``split: predefined``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.data.manifest import load_dataset
from manipred.core.errors import DataError
from manipred.data.importers.ts import read_ts

HEADER = """# a tiny generated problem in the UEA multivariate format
@problemName TinyGlove
@timeStamps false
@missing false
@univariate false
@dimensions 3
@equalLength false
@classLabel true grasp push lift
@data
"""


def write_ts(path: Path, n: int, seed: int) -> Path:
    """``n`` cases of 3 dimensions, lengths 12..19, class-dependent offsets (learnable), classes in turn."""
    rng = np.random.default_rng(seed)
    lines = []
    for i in range(n):
        c = i % 3
        T = int(rng.integers(12, 20))
        x = rng.normal(scale=0.3, size=(3, T)) + np.eye(3)[c][:, None] * np.linspace(0, 2, T)
        lines.append(":".join(",".join(f"{v:.4f}" for v in d) for d in x) + f":{['grasp', 'push', 'lift'][c]}")
    path.write_text(HEADER + "\n".join(lines) + "\n")
    return path


def test_read_ts_multivariate_unequal_length(tmp_path):
    ts = read_ts(write_ts(tmp_path / "a.ts", 6, 0))
    assert ts.problem == "TinyGlove" and ts.labels == ["grasp", "push", "lift"]
    assert len(ts.series) == 6 and all(x.shape[1] == 3 and x.dtype == np.float32 for x in ts.series)
    assert len({x.shape[0] for x in ts.series}) > 1
    assert ts.targets[:3] == ["grasp", "push", "lift"]


def test_univariate_ucr_line(tmp_path):
    p = tmp_path / "u.ts"
    p.write_text("@problemName U\n@univariate true\n@classLabel true 1 2\n@data\n1,2,3,4:1\n4,3,2,1:2\n")
    ts = read_ts(p)
    assert [x.shape for x in ts.series] == [(4, 1), (4, 1)] and ts.targets == ["1", "2"]
    np.testing.assert_array_equal(ts.series[1][:, 0], [4, 3, 2, 1])


@pytest.mark.parametrize("body,expect", [
    ("@classLabel true a b\n@data\n1,?,3:a\n", "line 3: dimension 1: '?' is not a number (missing values"),
    ("@classLabel true a b\n@data\n1,2:c\n", "line 3: class 'c' not declared"),
    ("@classLabel true a b\n@data\n1,2:3,4:a\n1,2:b\n", "line 4: 1 dimensions, earlier cases have 2"),
    ("@classLabel true a b\n@data\n1,2:3:a\n", "line 3: dimensions of one case differ in length"),
    ("@timeStamps true\n@classLabel true a\n@data\n(0,1):a\n", "@timeStamps true is not supported"),
    ("@classLabel false\n@data\n1,2\n", "needs '@classLabel true LABEL ...'"),
    ("@classLabel true a\n", "no @data line"),
    ("@classLabel true a\n@data\n", "no cases after @data"),
    ("hello\n", "line 1: expected a @tag header line"),
])
def test_bad_ts_one_line_naming_file_and_line(tmp_path, body, expect):
    p = tmp_path / "bad.ts"
    p.write_text(body)
    with pytest.raises(DataError, match=None) as e:
        read_ts(p)
    assert str(p) in str(e.value) and expect in str(e.value) and "\n" not in str(e.value)


def test_import_writes_predefined_split_without_touch(tmp_path, capsys):
    tr, te = write_ts(tmp_path / "TinyGlove_TRAIN.ts", 9, 1), write_ts(tmp_path / "TinyGlove_TEST.ts", 6, 2)
    out = tmp_path / "ds"
    assert main(["import", "ts", str(tr), str(te), "--out", str(out)]) == 0
    assert "9 train + 6 test sequences, 3 classes" in capsys.readouterr().out
    ds = load_dataset(out)
    assert ds.info["actions"] == {"TinyGlove": ["grasp", "push", "lift"]}
    assert [r.split for r in ds.records] == ["train"] * 9 + ["test"] * 6
    assert {r.touch_frame for r in ds.records} == {-1}
    x = np.load(ds.records[0].features)
    np.testing.assert_array_equal(x, read_ts(tr).series[0])
    # never overwritten without --force; with --force replaced whole
    capsys.readouterr()
    assert main(["import", "ts", str(tr), str(te), "--out", str(out)]) == 2
    assert "already holds a dataset (pass --force" in capsys.readouterr().err
    assert main(["import", "ts", str(te), str(te), "--out", str(out), "--force"]) == 0
    assert len(load_dataset(out).records) == 12
    assert not list(tmp_path.glob(".*.tmp"))


def test_failed_import_leaves_nothing(tmp_path, monkeypatch, capsys):
    """The disk fills up while the third sequence is written: --out is not created, no temp folder is
    left. Broken on purpose: writing straight into --out (no staging folder) leaves features/ behind and
    fails this test."""
    import errno

    import manipred.data.importers.ts as tsmod
    from manipred.core.io import save_npy

    calls = []

    def fill(path, x):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        save_npy(path, x)

    monkeypatch.setattr(tsmod, "save_npy", fill)
    tr = write_ts(tmp_path / "a.ts", 6, 0)
    assert main(["import", "ts", str(tr), str(tr), "--out", str(tmp_path / "ds")]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists() and not list(tmp_path.glob(".*"))
    # a bad test file is refused before anything is written
    bad = tmp_path / "b.ts"
    bad.write_text(HEADER + "1,2:3,4:5,6:grasp\n1,2:3,4:5,x:push\n")
    assert main(["import", "ts", str(tr), str(bad), "--out", str(tmp_path / "ds")]) == 2
    assert "b.ts line 11: dimension 3: 'x' is not a number" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists() and not list(tmp_path.glob(".*"))


@pytest.mark.slow
def test_ts_pair_imports_and_fits_predefined(tmp_path):
    tr, te = write_ts(tmp_path / "tr.ts", 12, 1), write_ts(tmp_path / "te.ts", 6, 2)
    out = tmp_path / "ds"
    assert main(["import", "ts", str(tr), str(te), "--out", str(out)]) == 0
    assert main(["validate", str(out)]) == 0
    cfg = {"seed_everything": 0,
           "plots": False, "trainer": {"max_epochs": 3, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(out)}, "split": "predefined",
                    "cache_dir": str(tmp_path / "cache"), "batch_size": 4},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 8}}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "cfg.yaml")]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["n_sequences"] == 6 and m["n_sequences_touch_known"] == 0 and m["acc_video"] is not None
    assert "touch frame known for 0 of 6 sequences" in (tmp_path / "run" / "report.md").read_text()
