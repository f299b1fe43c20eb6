"""Video files and frame folders: counts, fps, order, and the errors for broken inputs."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from manipred.data.video import count_frames, iter_frames, open_source, probe, read_frames
from manipred.core.errors import DataError

from tests.conftest import BOX_MP4  # noqa: E402


def write_video(path: Path, n: int = 20, fps: float = 25.0, size=(64, 48), fourcc: str = "mp4v") -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert w.isOpened(), f"no {fourcc} encoder in this OpenCV build"
    for i in range(n):
        w.write(np.full((size[1], size[0], 3), i * 10, np.uint8))
    w.release()
    return path


def write_folder(folder: Path, n: int = 12, size=(40, 30)) -> Path:
    folder.mkdir()
    for i in range(n):  # unpadded names: natural order must put f2 before f10
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((size[1], size[0], 3), i * 20, np.uint8))
    (folder / "notes.txt").write_text("not a frame")
    return folder


@pytest.mark.parametrize("ext,fourcc", [("mp4", "mp4v"), ("avi", "MJPG")])
def test_probe_and_read_video(tmp_path, ext, fourcc):
    p = write_video(tmp_path / f"clip.{ext}", fourcc=fourcc)
    info = probe(p)
    assert (info.n_frames, info.width, info.height) == (20, 64, 48)
    assert info.fps == pytest.approx(25.0)
    assert count_frames(p) == 20 and probe(p, exact=True).n_frames == 20
    frames = read_frames(p, expected_frames=20)
    assert frames.shape == (20, 48, 64, 3) and frames.dtype == np.uint8
    assert np.all(np.diff(frames[:, 24, 32, 0].astype(int)) > 0)  # in order (brightness ramp)
    assert sum(1 for _ in iter_frames(p)) == 20


def test_frame_folder(tmp_path):
    d = write_folder(tmp_path / "frames")
    info = probe(d, fps=15)
    assert (info.n_frames, info.fps, info.width, info.height) == (12, 15.0, 40, 30)
    frames = read_frames(d, expected_frames=12)
    assert frames.shape == (12, 30, 40, 3)
    assert list(frames[:, 0, 0, 0]) == [i * 20 for i in range(12)]  # natural order f0..f11


def test_folder_frame_of_other_size_names_the_file(tmp_path):
    d = write_folder(tmp_path / "frames", n=5)
    cv2.imwrite(str(d / "f3.png"), np.zeros((31, 40, 3), np.uint8))
    with pytest.raises(DataError, match=r"f3\.png: frame 3 is 40×31"):
        read_frames(d)


def test_zero_frame_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="empty: no frames"):
        probe(tmp_path / "empty")
    with pytest.raises(DataError, match="no frames"):
        read_frames(tmp_path / "empty")


def test_missing_and_unreadable(tmp_path):
    with pytest.raises(DataError, match=r"nope\.mp4: cannot open video \(file does not exist\)"):
        probe(tmp_path / "nope.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 10)
    with pytest.raises(DataError, match=r"junk\.mp4: cannot open video"):
        read_frames(junk)


def test_truncated_mp4_names_the_file(tmp_path):
    p = write_video(tmp_path / "clip.mp4")
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])  # the index (moov) is at the end: gone
    with pytest.raises(DataError, match=r"cut\.mp4: "):
        read_frames(cut, expected_frames=20)


def test_truncated_avi_reports_frame(tmp_path):
    p = write_video(tmp_path / "clip.avi", fourcc="MJPG")
    cut = tmp_path / "cut.avi"
    cut.write_bytes(p.read_bytes()[: int(p.stat().st_size * 0.9)])
    info = probe(cut)
    assert info.reported_frames == 20 and 0 < info.n_frames < 20  # the container's count is not trusted
    with pytest.raises(DataError, match=rf"cut\.avi: truncated at frame {info.n_frames} of 20"):
        read_frames(cut, expected_frames=20)
    with pytest.raises(DataError, match=r"clip\.avi: has more than the expected 10 frames"):
        read_frames(p, expected_frames=10)


def test_open_source_file_and_camera(tmp_path):
    p = write_video(tmp_path / "clip.avi", n=7, fourcc="MJPG")
    with open_source(str(p)) as src:
        assert src.fps == pytest.approx(25.0)
        frames = list(src)
        assert len(frames) == 7 and src.read() is None
    src = open_source(str(write_folder(tmp_path / "frames", n=3)), fps=12)
    assert src.fps == 12 and sum(1 for _ in src) == 3
    src.release()
    with pytest.raises(DataError, match=r"^camera:97: cannot open camera"):
        open_source("camera:97")
    with pytest.raises(DataError, match=r"camera:x: cannot open camera \(expected camera:N"):
        open_source("camera:x")


def test_real_clip_count_lies_and_truncation(tmp_path):
    info = probe(BOX_MP4)
    assert (info.width, info.height, info.n_frames) == (640, 480, 455)
    assert info.reported_frames == 456  # the container claims one frame more than decodes
    cut = tmp_path / "box_cut.mp4"  # moov first: a cut file opens but ends early
    cut.write_bytes(BOX_MP4.read_bytes()[: BOX_MP4.stat().st_size // 8])
    n = probe(cut).n_frames
    assert 0 < n < 120
    with pytest.raises(DataError, match=rf"box_cut\.mp4: truncated at frame {n} of 455"):
        read_frames(cut, expected_frames=455)
