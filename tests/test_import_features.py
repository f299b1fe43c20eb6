"""``manipred import features``: .npy / .npz / .mat (v5 through scipy, v7.3 through h5py) with a labels CSV;
one .mat may hold many sequences; every array is checked for shape, dtype and NaN."""
from __future__ import annotations

import csv

import h5py
import numpy as np
import pytest
import scipy.io

from manipred.apps.cli import main
from manipred.data.manifest import load_dataset
from manipred.core.errors import DataError
from manipred.data.importers.features import MatFile, import_features


def seqs(n=3, dim=4, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(int(rng.integers(5, 9)), dim)) for _ in range(n)]


def labels(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def write_v73_cell(path, name, mats):
    """A MATLAB v7.3 (HDF5) file holding the cell array ``name`` of matrices, in MATLAB's layout:
    each matrix stored transposed (column-major) under #refs#, the cell a dataset of object references."""
    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        rr = []
        for i, m in enumerate(mats):
            d = refs.create_dataset(f"r{i}", data=np.asarray(m).T)
            d.attrs["MATLAB_class"] = np.bytes_("double")
            rr.append(d.ref)
        c = f.create_dataset(name, data=np.array(rr, dtype=h5py.ref_dtype).reshape(len(mats), 1))
        c.attrs["MATLAB_class"] = np.bytes_("cell")
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: test HDF5 schema 1.00 .".ljust(128))


def test_mat_v5_cell_and_struct_array(tmp_path):
    s = seqs()
    cell = np.empty((1, 3), dtype=object)
    for i, x in enumerate(s):
        cell[0, i] = x
    st = np.zeros((1, 3), dtype=[("feat", object), ("name", object)])
    for i, x in enumerate(s):
        st[0, i] = (x, f"n{i}")
    scipy.io.savemat(tmp_path / "c.mat", {"seqs": cell, "other": np.eye(2)})
    scipy.io.savemat(tmp_path / "s.mat", {"data": st})
    with pytest.raises(DataError, match="holds variables other, seqs; choose one with --variable"):
        MatFile(tmp_path / "c.mat", None, None)
    m = MatFile(tmp_path / "c.mat", "seqs", None)
    assert not m.h5 and len(m.items) == 3
    np.testing.assert_allclose(m.get("2")[0], s[2])
    with pytest.raises(DataError, match="name the field holding the matrices with --field"):
        MatFile(tmp_path / "s.mat", None, None)
    m = MatFile(tmp_path / "s.mat", None, "feat")
    np.testing.assert_allclose(m.get("1")[0], s[1])


def test_mat_v73_cell_transposed_back(tmp_path):
    """Broken on purpose: not transposing h5py's column-major matrices gives D×T arrays and fails here."""
    s = seqs(dim=3)
    write_v73_cell(tmp_path / "c73.mat", "seqs", s)
    m = MatFile(tmp_path / "c73.mat", None, None)
    assert m.h5 and len(m.items) == 3
    for i, x in enumerate(s):
        np.testing.assert_allclose(m.get(str(i))[0], x)


def test_import_npy_npz_mat_v5_v73_together(tmp_path, capsys):
    s = seqs(n=4)
    src = tmp_path / "src"
    src.mkdir()
    np.save(src / "a.npy", s[0])
    np.savez(src / "b.npz", first=s[1], second=s[2])
    cell = np.empty((2, 1), dtype=object)
    cell[0, 0], cell[1, 0] = s[2], s[3]
    scipy.io.savemat(src / "c.mat", {"seqs": cell})
    write_v73_cell(src / "d.mat", "seqs", [s[0], s[3]])
    rows = [{"file": "a.npy", "index": "", "subject": "s1", "object": "cup", "action": "drink", "touch_frame": "2"},
            {"file": "b.npz", "index": "first", "subject": "s1", "object": "cup", "action": "pour", "touch_frame": ""},
            {"file": "b.npz", "index": "second", "subject": "s2", "object": "cup", "action": "drink", "touch_frame": ""},
            {"file": "c.mat", "index": "0", "subject": "s2", "object": "sponge", "action": "wipe", "touch_frame": ""},
            {"file": "c.mat", "index": "1", "subject": "s3", "object": "cup", "action": "pour", "touch_frame": ""},
            {"file": "d.mat", "index": "0", "subject": "s3", "object": "sponge", "action": "wipe", "touch_frame": ""},
            {"file": "d.mat", "index": "1", "subject": "s3", "object": "cup", "action": "drink", "touch_frame": ""}]
    lab = labels(tmp_path / "labels.csv", rows)
    out = tmp_path / "ds"
    assert main(["import", "features", str(src), "--labels", str(lab), "--out", str(out), "--variable", "seqs"]) == 0
    assert "7 feature sequences (4 dimensions), 2 object(s), 3 class(es)" in capsys.readouterr().out
    ds = load_dataset(out)
    assert ds.info["actions"] == {"cup": ["drink", "pour"], "sponge": ["wipe"]}
    ids = [r.seq_id for r in ds.records]
    assert ids == ["a", "b_first", "b_second", "c_0", "c_1", "d_0", "d_1"]
    want = [s[0], s[1], s[2], s[2], s[3], s[0], s[3]]
    for r, x in zip(ds.records, want):
        np.testing.assert_allclose(np.load(r.features), x.astype(np.float32))
        assert r.n_frames == len(x)
    assert [r.touch_frame for r in ds.records] == [2, -1, -1, -1, -1, -1, -1]


@pytest.mark.parametrize("make,expect", [
    (lambda d: np.save(d / "x.npy", np.array([[1.0, np.nan], [0, 0], [1, 1]])), "x.npy: NaN or inf at frame 0"),
    (lambda d: np.save(d / "x.npy", np.zeros((3, 2, 2))), "x.npy: shape (3, 2, 2), expected 2-D T×D"),
    (lambda d: np.save(d / "x.npy", np.zeros((1, 5))), "expected T×D with T >= 2 frames (a row vector?"),
    (lambda d: np.save(d / "x.npy", np.array([["a", "b"], ["c", "d"]])), "dtype <U1 is not real numeric"),
    (lambda d: (d / "x.npy").write_bytes(b"garbage"), "x.npy: not a readable .npy file"),
    (lambda d: None, "x.npy: file does not exist"),
])
def test_bad_arrays_one_line(tmp_path, make, expect):
    src = tmp_path / "src"
    src.mkdir()
    make(src)
    lab = labels(tmp_path / "l.csv", [{"file": "x.npy", "object": "cup", "action": "drink"}])
    with pytest.raises(DataError) as e:
        import_features(src, lab, tmp_path / "ds")
    assert expect in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "ds").exists()


def test_dimension_mismatch_and_several_problems_each_named(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    np.save(src / "a.npy", np.zeros((4, 3)))
    np.save(src / "b.npy", np.zeros((4, 5)))
    np.savez(src / "c.npz", u=np.zeros((4, 3)), v=np.zeros((4, 3)))
    rows = [{"file": f, "object": "cup", "action": "drink"} for f in ("a.npy", "b.npy", "c.npz")]
    lab = labels(tmp_path / "l.csv", rows)
    with pytest.raises(DataError, match=r"2 inputs refused \(1 unreadable file, 1 bad array\); nothing written"):
        import_features(src, lab, tmp_path / "ds")
    err = capsys.readouterr().err
    assert "b.npy: 5 feature dimensions, earlier sequences have 3" in err
    assert "c.npz: holds arrays u, v; give each labels row an index" in err
    assert import_features(src, lab, tmp_path / "ds", skip_bad=True)["imported"] == 1
