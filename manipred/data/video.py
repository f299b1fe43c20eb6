"""Reading videos (mp4/avi/... via OpenCV), frame folders and cameras. Frames are BGR uint8 H×W×3 (OpenCV's
order) everywhere in this module.

``CAP_PROP_FRAME_COUNT`` comes from the container and lies for some files (one frame too many; a file cut short
keeps its full index), so ``probe`` verifies it by seeking to the last frame and counts every frame when that
fails; ``read_frames`` checks the count again as it decodes. Frame folders: .png/.jpg/.jpeg files (any case) in
natural order (``2.png`` before ``10.png``), every frame the first frame's size.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Generator, Iterator

import cv2
import numpy as np

from manipred.core.errors import DataError

IMAGE_EXTS = (".png", ".jpg", ".jpeg")


@dataclass
class VideoInfo:
    path: Path
    n_frames: int  # decodable frames (verified, see module docstring)
    fps: float
    width: int
    height: int
    reported_frames: int | None = None  # what the container claimed (None for folders / when absent)
    vfr: str = ""  # how the frame rate varies, where it does (``importers.videos.probe_video``)


def _natural_key(p: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def _open_capture(path: Path) -> cv2.VideoCapture:
    if not path.exists():
        raise DataError(f"{path}: cannot open video (file does not exist)")
    if not path.is_file():
        raise DataError(f"{path}: cannot open video (not a regular file)")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        cap = cv2.VideoCapture(str(path))  # any other backend
    if not cap.isOpened():
        cap.release()
        raise DataError(f"{path}: cannot open video (not a video OpenCV can decode, or the file is damaged)")
    return cap


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: cannot read frame image (damaged or not an image)")
    return img


def _folder_files(folder: Path) -> list[Path]:
    try:
        files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS),
                       key=_natural_key)
    except OSError as e:
        raise DataError(f"{folder}: cannot open video (cannot list frame folder: {e})") from None
    if not files:
        raise DataError(f"{folder}: no frames (frame folder has no .png/.jpg/.jpeg files)")
    return files


def _read(cap: cv2.VideoCapture) -> np.ndarray | None:
    """The next frame (a grey one as BGR), or None at the end."""
    ok, frame = cap.read()
    if not ok or frame is None:
        return None
    return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.ndim == 2 else frame


def _fps_of(cap: cv2.VideoCapture, default: float) -> float:
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    return fps if np.isfinite(fps) and 0.1 < fps < 1000 else float(default)


def count_frames(path: str | Path) -> int:
    """Decodable frames of a video file, counted by grabbing every frame (one full decode pass)."""
    cap = _open_capture(Path(path))
    try:
        return sum(1 for _ in iter(cap.grab, False))
    finally:
        cap.release()


def _verified_count(cap: cv2.VideoCapture, reported: int) -> int | None:
    """``reported`` if the frame at reported-1 decodes and the one after does not, else None."""
    if reported <= 0 or (reported > 1 and not cap.set(cv2.CAP_PROP_POS_FRAMES, reported - 1)) or not cap.grab():
        return None
    pos = cap.get(cv2.CAP_PROP_POS_FRAMES)
    landed = not pos or int(round(pos)) == reported  # a seek that landed elsewhere is not trusted
    return reported if landed and not cap.grab() else None


def probe(path: str | Path, fps: float = 30.0, exact: bool = False) -> VideoInfo:
    """Frame count, fps and size of a video file or a frame folder (``fps`` is used for folders, and for
    files whose container gives no usable rate); ``exact`` counts the frames without trusting the container."""
    path = Path(path)
    if path.is_dir():
        files = _folder_files(path)
        h, w = _read_image(files[0]).shape[:2]
        return VideoInfo(path, len(files), float(fps), int(w), int(h), None)
    cap = _open_capture(path)
    try:
        rate = _fps_of(cap, fps)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        raw = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        reported = int(raw) if raw and np.isfinite(raw) and raw > 0 else None
        # the container's count, or one less (a common off-by-one)
        n = None if exact or reported is None else _verified_count(cap, reported) or _verified_count(cap, reported - 1)
    finally:
        cap.release()
    n = n or count_frames(path)
    if n == 0:
        raise DataError(f"{path}: no decodable frames (the video is empty or damaged)")
    if w <= 0 or h <= 0:
        h, w = next(iter_frames(path)).shape[:2]
    return VideoInfo(path, n, rate, w, h, reported)


def iter_frames(path: str | Path, fps: float = 30.0) -> Iterator[np.ndarray]:
    """The frames of a video file or frame folder, in order (``fps`` is accepted for symmetry with ``probe``).
    ``DataError`` for a source that cannot open, has no frames, or (folders) a frame of another size."""
    path = Path(path)
    if path.is_dir():
        files = _folder_files(path)
        first = None
        for i, f in enumerate(files):
            img = _read_image(f)
            first = first or img.shape
            if img.shape != first:
                raise DataError(f"{f}: frame {i} is {img.shape[1]}×{img.shape[0]}, but the first frame "
                                f"({files[0].name}) is {first[1]}×{first[0]}")
            yield img
        return
    cap = _open_capture(path)
    try:
        n = 0
        while (frame := _read(cap)) is not None:
            n += 1
            yield frame
        if n == 0:
            raise DataError(f"{path}: no decodable frames (the video is empty or damaged)")
    finally:
        cap.release()


def read_frames(path: str | Path, expected_frames: int | None = None, fps: float = 30.0) -> np.ndarray:
    """All frames as a T×H×W×3 array; with ``expected_frames`` (the manifest's n_frames) fewer or more frames
    than that are a ``DataError`` (decoding stops at the first extra one)."""
    path = Path(path)
    frames: list[np.ndarray] = []
    for frame in iter_frames(path, fps):
        frames.append(frame)
        if expected_frames is not None and len(frames) > expected_frames:
            raise DataError(f"{path}: has more than the expected {expected_frames} frames "
                            f"(check n_frames in the manifest)")
    if expected_frames is not None and len(frames) < expected_frames:
        raise DataError(f"{path}: truncated at frame {len(frames)} of {expected_frames}")
    return np.stack(frames)


class FrameSource:
    """A live or file source for streaming: ``read() -> frame | None`` (None at the end), ``fps``,
    ``release()``; also an iterator and a context manager."""

    def __init__(self, name: str, fps: float, cap: cv2.VideoCapture | None = None,
                 frames: Generator[np.ndarray, None, None] | None = None) -> None:
        self.name, self.fps, self._cap, self._frames = name, float(fps), cap, frames

    def read(self) -> np.ndarray | None:
        if self._cap is not None:
            return _read(self._cap)
        return next(self._frames, None) if self._frames is not None else None

    def release(self) -> None:
        if self._cap is not None:
            self._cap.release()
        if self._frames is not None:
            self._frames.close()
        self._cap = self._frames = None

    def __iter__(self) -> Iterator[np.ndarray]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


_CAMERA = re.compile(r"^camera:(\d+)$")


def open_source(source: str | Path, fps: float = 30.0) -> FrameSource:
    """Open ``camera:N`` (OpenCV device N) or a video file / frame folder for frame-by-frame reading."""
    s = str(source)
    m = _CAMERA.match(s.strip())
    if m:
        cap = cv2.VideoCapture(int(m.group(1)))
        if not cap.isOpened():
            cap.release()
            raise DataError(f"{s}: cannot open camera (no such device, or it is busy or not permitted)")
        return FrameSource(s, _fps_of(cap, fps), cap=cap)
    if s.startswith("camera:"):
        raise DataError(f"{s}: cannot open camera (expected camera:N with N a device number, e.g. camera:0)")
    path = Path(s)
    if path.is_dir():
        _folder_files(path)  # fail now, not at the first read
        return FrameSource(s, float(fps), frames=iter_frames(path, fps))
    cap = _open_capture(path)
    return FrameSource(s, _fps_of(cap, fps), cap=cap)
