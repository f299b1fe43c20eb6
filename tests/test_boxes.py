"""Box files with missing frames, formats of other tools, and the coverage ``validate`` reports."""
from __future__ import annotations

import numpy as np
import pytest

from manipred.apps.cli import main
from manipred.data.boxes import convert_box_file, coverage, read_boxes_file, to_xyxy
from manipred.data.manifest import load_dataset, read_boxes, write_dataset
from manipred.core.errors import DataError


def test_missing_rows_empty_nan_and_visible(tmp_path):
    """Broken on purpose: treating visible=0 rows as boxes (ignoring the column) fails the NaN row check."""
    p = tmp_path / "b.csv"
    p.write_text("x0,y0,x1,y1,visible\n1,2,3,4,1\n,,,,0\nnan,nan,nan,nan,\n5,6,7,8,0\n1,1,2,2,\n")
    b = read_boxes_file(p, 5)
    assert b.shape == (5, 4) and b.dtype == np.float64
    np.testing.assert_array_equal(np.isnan(b).all(1), [False, True, True, True, False])
    np.testing.assert_array_equal(b[0], [1, 2, 3, 4])
    assert coverage(b) == pytest.approx(0.4)


def test_frame_column_lists_only_frames_with_a_box(tmp_path):
    p = tmp_path / "b.csv"
    p.write_text("frame,x0,y0,x1,y1\n3,1,2,3,4\n0,0,0,1,1\n")
    b = read_boxes_file(p, 5)
    np.testing.assert_array_equal(~np.isnan(b).any(1), [True, False, False, True, False])


@pytest.mark.parametrize("text,expect", [
    ("x0,y0,x1,y1\n1,2,,4\n", "line 2: some coordinates empty, others not"),
    ("x0,y0,x1,y1,visible\n,,,,1\n", "line 2: visible is 1 but the coordinates are empty"),
    ("x0,y0,x1,y1\n3,2,1,4\n", "frame 0: negative box width or height"),
    ("x0,y0,x1,y1\n1,2,3,4\n1,2,3,4\n", "2 box rows but n_frames=1"),
    ("x,y,w,h\n1,2,3,4\n", "expected x0,y0,x1,y1"),
    ("x0,y0,x1,y1\n1,a,3,4\n", "line 2: 'a' is not a number"),
    ("x0,y0,x1,y1\n1,inf,3,4\n", "line 2: infinite coordinate"),
])
def test_bad_box_files(tmp_path, text, expect):
    p = tmp_path / "b.csv"
    p.write_text(text)
    with pytest.raises(DataError, match=None) as e:
        read_boxes_file(p, 1)
    assert expect in str(e.value) and str(p) in str(e.value)


def test_formats_convert_to_pixel_corners():
    want = np.array([[10.0, 20.0, 50.0, 80.0]])
    np.testing.assert_allclose(to_xyxy(want, "xyxy", False, 100, 100), want)
    np.testing.assert_allclose(to_xyxy(np.array([[10, 20, 40, 60]]), "xywh", False, 0, 0), want)
    np.testing.assert_allclose(to_xyxy(np.array([[30, 50, 40, 60]]), "cxcywh", False, 0, 0), want)
    np.testing.assert_allclose(to_xyxy(np.array([[0.1, 0.2, 0.4, 0.6]]), "xywh", True, 100, 100), want)


def test_convert_detector_file_with_gaps(tmp_path):
    src, dst = tmp_path / "det.txt", tmp_path / "out.csv"
    src.write_text("frame,cx,cy,w,h,visible\n0,0.5,0.5,0.2,0.4,1\n2,0.5,0.5,0.2,0.4,1\n3,0.1,0.1,0.1,0.1,0\n")
    cov = convert_box_file(src, dst, 4, "cxcywh", True, 200, 100)
    assert cov == 0.5
    b = read_boxes_file(dst, 4)
    np.testing.assert_allclose(b[0], [80, 30, 120, 70])
    assert np.isnan(b[1]).all() and np.isnan(b[3]).all()
    headerless = tmp_path / "h.csv"
    headerless.write_text("0,0,10,10\n,,,\n")
    assert convert_box_file(headerless, dst, 2, "xywh") == 0.5
    with pytest.raises(DataError, match="--box-normalised but coordinates go up to 10.0"):
        convert_box_file(headerless, dst, 2, "xywh", normalised=True, width=100, height=100)


def test_validate_reports_coverage(feature_dataset, capsys):
    import csv
    import json

    rows = list(csv.DictReader(open(feature_dataset / "manifest.csv")))
    n = int(rows[0]["n_frames"])
    (feature_dataset / "boxes").mkdir()
    lines = ["x0,y0,x1,y1,visible"] + ["1,1,5,5,1" if i % 4 else ",,,,0" for i in range(n)]
    (feature_dataset / "boxes" / "a.csv").write_text("\n".join(lines) + "\n")
    rows[0]["boxes"] = "boxes/a.csv"
    write_dataset(feature_dataset, json.loads((feature_dataset / "dataset.json").read_text()), rows)
    b = read_boxes(load_dataset(feature_dataset).records[0])
    pct = round(100 * coverage(b))
    assert main(["validate", str(feature_dataset)]) == 0
    out = capsys.readouterr().out
    assert f"boxes/a.csv: box file covers {pct} % of frames" in out
    assert f"box files for 1 of {len(rows)} sequences; they cover {pct} % of their frames" in out
