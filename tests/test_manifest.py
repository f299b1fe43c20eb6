import json

import numpy as np
import pytest

from manipred.data import glove
from manipred.data.manifest import Problems, load_dataset, read_forces, write_dataset
from manipred.data.splits import folds, select_fold
from manipred.core.errors import ConfigError, DataError
from tests.conftest import make_feature_dataset


def test_feature_dataset_loads(feature_dataset):
    ds = load_dataset(feature_dataset)
    assert len(ds.records) == 3 * 6 * 3 and ds.class_names[0] == "cup/drink"


def _rewrite(root, fn):
    import csv
    rows = list(csv.DictReader(open(root / "manifest.csv")))
    fn(rows)
    info = json.loads((root / "dataset.json").read_text())
    write_dataset(root, info, rows)


@pytest.mark.parametrize("mutate,expect", [
    (lambda rows: rows[0].update(touch_frame="999"), "field touch_frame: 999 outside"),
    (lambda rows: rows[1].update(seq_id=rows[0]["seq_id"]), "duplicate"),
    (lambda rows: rows[0].update(action="juggle"), "field action: 'juggle' not among cup's declared actions"),
    (lambda rows: rows[0].update(features="features/nope.npy"), "does not exist"),
    (lambda rows: rows[0].update(n_frames="abc"), "field n_frames: 'abc' is not an integer"),
    (lambda rows: rows.clear(), "empty dataset"),
])
def test_bad_manifest_rows_name_file_row_field(tmp_path, mutate, expect):
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    _rewrite(root, mutate)
    with pytest.raises(DataError, match=expect) as e:
        load_dataset(root)
    assert "\n" not in str(e.value)


def test_collects_every_problem(tmp_path):
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    _rewrite(root, lambda rows: (rows[0].update(touch_frame="-1"), rows[1].update(object="plate")))
    p = Problems()
    load_dataset(root, problems=p)
    assert len(p.items) == 2 and "row 1" in p.items[0] and "row 2" in p.items[1]


def test_missing_column_and_nan_forces(tmp_path):
    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    text = (root / "manifest.csv").read_text().replace("n_frames", "frames")
    (root / "manifest.csv").write_text(text)
    with pytest.raises(DataError, match="missing column"):
        load_dataset(root)
    root = make_feature_dataset(tmp_path / "e", subjects=2, reps=1)
    f = sorted((root / "forces").iterdir())[0]
    lines = f.read_text().splitlines()
    lines[3] = "nan,1,1,1"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="NaN or inf force"):
        load_dataset(root)


def test_glove_roundtrip_and_timestamped_log(tmp_path):
    g = {"v_in": 5.0, "c1": 0.8, "c2": 0.05, "mains_hz": 50}
    fs, fps, n = 240.0, 30.0, 60
    t = np.arange(int(n / fps * fs)) / fs
    true = np.stack([2 + np.sin(2 * np.pi * 0.7 * t + k) for k in range(4)], 1)
    volts = glove.newtons_to_volts(true, g["v_in"], g["c1"], g["c2"])
    volts_noisy = volts + 0.01 * np.sin(2 * np.pi * 50 * t)[:, None]
    assert np.allclose(glove.volts_to_newtons(volts, **{k: g[k] for k in ("v_in", "c1", "c2")}), true)
    root = tmp_path / "haf"
    (root / "forces").mkdir(parents=True)
    (root / "features").mkdir()
    np.save(root / "features" / "a.npy", np.zeros((n, 3), np.float32))
    np.savetxt(root / "forces" / "a.csv", np.column_stack([t, volts_noisy]), delimiter=",",
               header="time,ring,middle,pointer,thumb", comments="")
    write_dataset(root, {"actions": {"cup": ["drink"]}, "forces": {"unit": "volt", "glove": g}},
                  [{"seq_id": "a", "subject": "s0", "object": "cup", "action": "drink", "n_frames": n,
                    "touch_frame": 3, "fps": fps, "features": "features/a.npy", "forces": "forces/a.csv"}])
    ds = load_dataset(root)
    got = read_forces(ds.records[0], ds.info)
    frame_t = np.arange(n) / fps
    want = np.stack([2 + np.sin(2 * np.pi * 0.7 * frame_t + k) for k in range(4)], 1)
    assert got.shape == (n, 4)
    assert np.abs(got - want)[5:-5].max() < 0.05  # notch removes the hum; edges suffer filter transients


def test_loso_folds_never_share_subjects(feature_dataset):
    recs = load_dataset(feature_dataset).records
    fs = folds(recs, "loso")
    assert len(fs) == 3
    for f in fs:
        assert not ({recs[i].subject for i in f.train} & {recs[i].subject for i in f.test})
        assert sorted(f.train + f.test) == list(range(len(recs)))
    assert select_fold(fs, "s1").name == "subject=s1"
    with pytest.raises(ConfigError, match="unknown fold"):
        select_fold(fs, "s9")
    kf = folds(recs, "kfold", k=3)
    assert len(kf) == 3 and sorted(sum((f.test for f in kf), ())) == list(range(len(recs)))


def test_repeated_loads_reuse_reads_but_see_changed_files(tmp_path):
    """Loading the same dataset again (crossval's folds, a sweep's runs) reuses what was read from unchanged
    files, and reads a file again once it changes: a corrupted force or feature file fails the next load."""
    import os

    root = make_feature_dataset(tmp_path / "d", subjects=2, reps=1)
    rec = load_dataset(root).records[0]
    first = read_forces(rec, {})
    first[:] = -1  # a caller's copy: what is kept stays as read
    assert (read_forces(rec, {}) >= 0).all()
    lines = rec.forces.read_text().splitlines()
    lines[3] = "nan,1,1,1"
    rec.forces.write_text("\n".join(lines) + "\n")
    os.utime(rec.forces, ns=(1, 1))  # a new modification time even on a coarse clock
    with pytest.raises(DataError, match="NaN or inf force"):
        load_dataset(root)
    root = make_feature_dataset(tmp_path / "e", subjects=2, reps=1)
    f = load_dataset(root).records[0].features
    arr = np.load(f)
    arr[2, 0] = np.inf
    np.save(f, arr)
    with pytest.raises(DataError, match="contains NaN or inf"):
        load_dataset(root)
