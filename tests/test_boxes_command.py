"""``manipred boxes`` (a tracker's boxes as data), box files with frames that have no hand, the count of frames
without a hand in ``extract``'s summary, and the real-clip config through extract / fit / stream."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from manipred.apps.cli import main
from manipred.data.manifest import load_dataset, read_boxes, write_dataset
from manipred.core.errors import DataError
from tests.conftest import BOX_MP4, REPO


def clip_dataset(root: Path) -> Path:
    """Two short sequences of box.mp4 (a hand in every frame) and one of grey frames (no hand)."""
    (root / "videos" / "grey").mkdir(parents=True)
    for t in range(12):
        cv2.imwrite(str(root / "videos" / "grey" / f"{t:04d}.png"), np.full((480, 640, 3), 127, np.uint8))
    shutil.copy(BOX_MP4, root / "videos" / "box.mp4")
    rows = [{"seq_id": sid, "subject": subj, "object": "box", "action": act, "n_frames": n, "touch_frame": 3,
             "fps": 30, "video": video}
            for sid, subj, act, n, video in (("a", "s1", "lift", 15, "videos/box.mp4"),
                                             ("b", "s2", "tilt", 18, "videos/box.mp4"),
                                             ("g", "s2", "lift", 12, "videos/grey"))]
    write_dataset(root, {"name": "clip", "actions": {"box": ["lift", "tilt"]}}, rows)
    return root


def config(tmp_path: Path, root: Path, tracker) -> Path:
    cfg = {"data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": tracker, "backbone": "hog",
                    "cache_dir": str(tmp_path / "cache")}}
    path = tmp_path / f"cfg-{tracker if isinstance(tracker, str) else tracker['name']}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_read_boxes_with_frames_without_a_hand(tmp_path):
    """What ``manipred boxes`` writes reads back: empty coordinates or visible=0 are NaN rows (the reader is
    ``manipred.data.boxes``); a partly empty row is an error naming the line."""
    root = clip_dataset(tmp_path / "d")
    (root / "boxes").mkdir()
    (root / "boxes" / "g.csv").write_text("x0,y0,x1,y1,visible\n" + "1,2,3,4,1\n" + ",,,,0\n" + "5,6,7,8,0\n"
                                          + ",,,,0\n" + "1,2,3,4,1\n" * 8)
    ds = load_dataset(root)
    rec = next(r for r in ds.records if r.seq_id == "g")
    rec.boxes = root / "boxes" / "g.csv"
    b = read_boxes(rec)
    assert b.shape == (12, 4) and np.isnan(b[1:4]).all() and np.isfinite(b[[0, 4]]).all()
    (root / "boxes" / "g.csv").write_text("x0,y0,x1,y1\n" + "1,,3,4\n" + "1,2,3,4\n" * 11)
    with pytest.raises(DataError, match="g.csv line 2: some coordinates empty"):
        read_boxes(rec)


@pytest.mark.slow
def test_boxes_command_then_boxes_tracker_reuses_them(tmp_path, capsys):
    """``manipred boxes`` with the learned tracker writes one file per sequence (grey frames: no hand, empty
    rows), ``--update-manifest`` points the manifest at them, and ``extract`` with ``tracker: boxes`` reads
    them and reports the frames without a hand per sequence. Broken on purpose once: writing every row
    with its box and visible=1 (``box_rows`` ignoring hand_visible) made this fail on the grey clip's rows."""
    root = clip_dataset(tmp_path / "d")
    assert main(["boxes", "--config", str(config(tmp_path, root, "mediapipe")), "--update-manifest"]) == 0
    out = capsys.readouterr().out
    assert "wrote 3 box files" in out
    lines = (root / "boxes-mediapipe" / "g.csv").read_text().splitlines()
    assert lines[0] == "x0,y0,x1,y1,visible" and len(lines) == 13 and set(lines[1:]) == {",,,,0"}
    a = np.loadtxt(root / "boxes-mediapipe" / "a.csv", delimiter=",", skiprows=1)
    assert a.shape == (15, 5) and (a[:, 4] == 1).all()
    ref = np.loadtxt(REPO / "tests" / "data" / "box_hands.csv", delimiter=",", skiprows=1)[:15, 1:5]
    from manipred.features.tracking.evaluate import box_iou

    assert (box_iou(a[:, :4], ref) > 0.5).all()
    ds = load_dataset(root)
    assert {r.seq_id: r.boxes.name for r in ds.records} == {"a": "a.csv", "b": "b.csv", "g": "g.csv"}
    assert main(["boxes", "--config", str(config(tmp_path, root, "mediapipe"))]) == 0  # resumes: nothing to do
    assert "wrote 0 box files" in capsys.readouterr().out
    assert main(["extract", "--config", str(config(tmp_path, root, "boxes"))]) == 0
    out = capsys.readouterr().out
    assert "frames without a hand: 12 of 45 in 1 of 3 sequences:" in out and "  g: 12/12" in out


@pytest.mark.slow
def test_real_clip_config_extract_fit_stream(tmp_path, capsys):
    """configs/real_box_mediapipe.yaml (the learned tracker on box.mp4) runs extract, fit and stream; the
    stream's JSON has hand_visible and boxes on the hand (reference boxes)."""
    cfg = yaml.safe_load((REPO / "configs" / "real_box_mediapipe.yaml").read_text())
    cfg["data"]["dataset"]["root"] = str(REPO / "tests" / "data" / "box_clip")
    cfg["data"]["cache_dir"] = str(tmp_path / "cache")
    cfg["trainer"].update(max_epochs=1, default_root_dir=str(tmp_path / "run"))
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["extract", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert "4 computed now" in out and "frames without a hand: 0 of 220" in out
    assert main(["fit", "--config", str(path)]) == 0
    jl = tmp_path / "out.jsonl"
    assert main(["stream", "--ckpt", str(tmp_path / "run" / "model.ckpt"), "--source", str(BOX_MP4),
                 "--jsonl", str(jl), "--max-frames", "40", "--video", str(tmp_path / "o.mp4")]) == 0
    recs = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(recs) == 40 and all(r["hand_visible"] is True for r in recs)
    from manipred.features.tracking.evaluate import box_iou

    ref = np.loadtxt(REPO / "tests" / "data" / "box_hands.csv", delimiter=",", skiprows=1)[:40, 1:5]
    assert (box_iou(np.array([r["box"] for r in recs]), ref) > 0.5).mean() >= 0.9
    assert (tmp_path / "o.mp4").stat().st_size > 0
