"""``manipred import videos``: a folder of clips named by a pattern or listed in a labels CSV."""
from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from manipred.apps.cli import main
from manipred.data.manifest import load_dataset, read_boxes
from manipred.core.errors import ConfigError, DataError
from manipred.data.importers.videos import compile_pattern, import_videos, probe_video, rate_of
from tests.conftest import BOX_MP4

PATTERN = "{subject}_{object}_{action}_{rep}.avi"


def clip(path, n=8, size=(40, 30), fps=25.0):
    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n):
        w.write(np.full((size[1], size[0], 3), 20 * i % 255, np.uint8))
    w.release()
    return path


@pytest.fixture
def clips(tmp_path):
    d = tmp_path / "clips"
    clip(d / "s1_cup_drink_1.avi", 8)
    clip(d / "s2_cup_pour_1.avi", 6)
    clip(d / "s2_sponge_wipe_2.avi", 7)
    (d / "notes.txt").write_text("not a video, ignored")
    return d


def test_pattern_import_declares_sorted_labels_and_links(clips, tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["import", "videos", str(clips), "--pattern", PATTERN, "--out", str(out)]) == 0
    assert "3 videos (linked), 2 object(s), 3 class(es), 2 subject(s)" in capsys.readouterr().out
    ds = load_dataset(out)
    assert ds.info["actions"] == {"cup": ["drink", "pour"], "sponge": ["wipe"]}
    r = {x.seq_id: x for x in ds.records}
    assert set(r) == {"s1_cup_drink_1", "s2_cup_pour_1", "s2_sponge_wipe_2"}
    assert r["s2_cup_pour_1"].n_frames == 6 and r["s2_cup_pour_1"].fps == pytest.approx(25.0)
    assert r["s1_cup_drink_1"].video.is_symlink() and r["s1_cup_drink_1"].touch_frame == -1


def test_copy_force_and_labels_csv(clips, tmp_path):
    out = tmp_path / "ds"
    lab = tmp_path / "labels.csv"
    with open(lab, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["video", "subject", "object", "action", "touch_frame", "split", "forces"])
        w.writerow(["s1_cup_drink_1.avi", "ann", "cup", "drink", "3", "train", "f1.csv"])
        w.writerow(["s2_cup_pour_1.avi", "ben", "cup", "pour", "", "test", ""])
    (clips / "f1.csv").write_text("ring,middle,pointer,thumb\n" + "1,2,3,4\n" * 8)
    import_videos(clips, out, labels=str(lab), copy=True)
    ds = load_dataset(out)
    assert [(x.subject, x.touch_frame, x.split) for x in ds.records] == [("ann", 3, "train"), ("ben", -1, "test")]
    assert not ds.records[0].video.is_symlink()
    assert ds.records[0].forces == out / "forces" / "f1.csv" and ds.records[1].forces is None
    with pytest.raises(DataError, match="already holds a dataset"):
        import_videos(clips, out, pattern=PATTERN)
    import_videos(clips, out, pattern=PATTERN, force=True)
    assert len(load_dataset(out).records) == 3
    assert not list(tmp_path.glob(".*"))


def test_bad_files_each_named_and_counted(clips, tmp_path, capsys):
    """One unreadable file, one name off the pattern, one duplicate id: each one line naming the file, the
    error counts them, nothing is written; --skip-bad imports the rest and the summary counts them.
    Broken on purpose: skipping the duplicate-id check lets both 'dup' files through and fails here."""
    (clips / "s3_cup_drink_1.avi").write_bytes(b"not a video" * 50)
    clip(clips / "badname.avi", 5)
    clip(clips / "s1_cup_drink_1.mp4", 5)  # same id as s1_cup_drink_1.avi
    with pytest.raises(DataError, match=r"3 inputs refused \(1 unreadable, 1 not matching the pattern, 1 duplicate id\)"):
        import_videos(clips, tmp_path / "ds", pattern="{subject}_{object}_{action}_{rep}.{*}")
    err = capsys.readouterr().err
    assert "s3_cup_drink_1.avi: cannot open video" in err or "s3_cup_drink_1.avi: no decodable frames" in err
    assert "badname.avi: name does not match --pattern" in err
    assert "s1_cup_drink_1.mp4: duplicate id 's1_cup_drink_1'" in err
    assert not (tmp_path / "ds").exists()
    s = import_videos(clips, tmp_path / "ds", pattern="{subject}_{object}_{action}_{rep}.{*}", skip_bad=True)
    assert s["imported"] == 3 and s["skipped"] == 3


def test_pattern_fields_and_subfolders(tmp_path):
    rx = compile_pattern("{subject}/{object}-{action}-{rep}.mp4")
    m = rx.match("alice/cup-drink-2.mp4")
    assert m.groupdict() == {"subject": "alice", "object": "cup", "action": "drink", "rep": "2"}
    assert rx.match("alice/cup-drink-2.avi") is None
    with pytest.raises(ConfigError, match=r"needs the field\(s\) \{action\}"):
        compile_pattern("{subject}_{object}.mp4")
    with pytest.raises(ConfigError, match=r"unknown field \{colour\}"):
        compile_pattern("{colour}_{object}_{action}.mp4")


def test_variable_frame_rate_detected():
    """Constant 30 fps with ms rounding is constant; a clip whose frames come 33 or 66 ms apart is not.
    Broken on purpose: a tolerance of 1.5 (150 %) reports no variable rate and fails here."""
    t = np.round(np.arange(60) * 1000 / 30)
    assert rate_of(t.tolist(), 30.0) == (30.0, "")
    rng = np.random.default_rng(0)
    gaps = np.where(rng.random(59) < 0.3, 66.7, 33.3)
    rate, msg = rate_of(np.concatenate([[0], np.cumsum(gaps)]).tolist(), 30.0)
    assert "variable frame rate" in msg and rate == pytest.approx(1000 * 59 / gaps.sum())


def test_real_clip_probe():
    p = probe_video(BOX_MP4)
    assert (p.n_frames, p.width, p.height, p.vfr) == (455, 640, 480, "")
    assert p.fps == pytest.approx(29.97, abs=0.01)


def test_boxes_from_another_tool(clips, tmp_path, capsys):
    bx = tmp_path / "det"
    bx.mkdir()
    lines = ["cx,cy,w,h"] + ["0.5,0.5,0.5,0.5" if i % 2 else "nan,nan,nan,nan" for i in range(8)]
    (bx / "s1_cup_drink_1.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "ds"
    import_videos(clips, out, pattern=PATTERN, boxes=str(bx), box_format="cxcywh", box_normalised=True)
    ds = load_dataset(out)
    rec = next(r for r in ds.records if r.seq_id == "s1_cup_drink_1")
    b = read_boxes(rec)
    np.testing.assert_allclose(b[1], [10, 7.5, 30, 22.5])
    assert np.isnan(b[0]).all()
    assert sum(r.boxes is not None for r in ds.records) == 1
    capsys.readouterr()
    assert main(["validate", str(out)]) == 0
    assert "box file covers 50 % of frames (4 of 8 without a box)" in capsys.readouterr().out
    assert json.loads((out / "dataset.json").read_text())["source"]["format"] == "videos"
