"""Frames for the annotation page: each clip is decoded once, in a thread and with the feature cache's reader (so
frame t here is frame t everywhere), into ``ROOT/.annotate/frames/<seq>/`` JPEGs. ``meta.json``, written last,
records the source's size and mtime: a changed video is decoded again."""
from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2

from manipred.core.errors import DataError
from manipred.core.io import atomic_path, write_json
from manipred.apps.webpage.serve import ApiError

CACHE_VERSION = 1


def _stamp(source: Path) -> dict:
    """What identifies a source's content: size and mtime of the file (of every frame file for a folder)."""
    if not source.exists():
        return {}
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.is_file())
        return {"files": len(files), "size": sum(p.stat().st_size for p in files),
                "mtime_ns": max((p.stat().st_mtime_ns for p in files), default=0)}
    st = source.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}


class ClipFrames:
    """One clip's frame files; ``start()`` decodes them in a thread, ``path(t)`` waits for frame t."""

    def __init__(self, source: Path, folder: Path, quality: int = 90) -> None:
        self.source, self.folder, self.quality = Path(source), Path(folder), int(quality)
        self.stop, self.cond = threading.Event(), threading.Condition()
        self.written, self.finished = 0, False  # frames 0..written-1 are on disk
        self.error: str | None = None
        self.size: tuple[int, int] | None = None  # (width, height)
        self.thread: threading.Thread | None = None
        self.stamp = _stamp(self.source)
        meta = self._read_meta()
        if meta is not None:
            self.written, self.finished, self.size = meta["n_frames"], True, (meta["width"], meta["height"])

    @property
    def version(self) -> str:
        return str(self.stamp.get("mtime_ns", 0))

    def _read_meta(self) -> dict | None:
        try:
            meta = json.loads((self.folder / "meta.json").read_text())
        except (OSError, ValueError):
            return None
        ok = (isinstance(meta, dict) and meta.get("version") == CACHE_VERSION and meta.get("stamp") == self.stamp
              and meta.get("source") == str(self.source.resolve()))
        return meta if ok else None

    def frame_file(self, t: int) -> Path:
        return self.folder / f"{t:06d}.jpg"

    def start(self) -> None:
        with self.cond:
            if self.finished or self.thread is not None:
                return
            self.thread = threading.Thread(target=self._decode, name=f"frames:{self.folder.name}", daemon=True)
            self.thread.start()

    def _decode(self) -> None:
        from manipred.data.video import iter_frames

        n, err = 0, None
        try:
            if not self.source.exists():
                raise DataError(f"{self.source}: video does not exist")
            self.folder.mkdir(parents=True, exist_ok=True)
            (self.folder / "meta.json").unlink(missing_ok=True)
            params = [cv2.IMWRITE_JPEG_QUALITY, self.quality]
            for frame in iter_frames(self.source):
                if self.stop.is_set():
                    return
                ok, buf = cv2.imencode(".jpg", frame, params)
                if not ok:
                    raise DataError(f"{self.source}: frame {n}: cannot encode as JPEG")
                with atomic_path(self.frame_file(n), suffix=".jpg") as tmp:
                    tmp.write_bytes(buf.tobytes())
                with self.cond:
                    if self.size is None:
                        self.size = (int(frame.shape[1]), int(frame.shape[0]))
                    n = self.written = n + 1
                    self.cond.notify_all()
            for stale in self.folder.glob("*.jpg"):  # frames of an earlier, longer version of the video
                if stale.stem.isdigit() and int(stale.stem) >= n:
                    stale.unlink()
            write_json(self.folder / "meta.json", {"version": CACHE_VERSION, "source": str(self.source.resolve()),
                                                   "stamp": self.stamp, "n_frames": n, "width": self.size[0],
                                                   "height": self.size[1]})
        except (DataError, OSError) as e:
            err = str(e).splitlines()[0]
        finally:
            with self.cond:
                self.finished, self.error = True, err
                self.cond.notify_all()

    def path(self, t: int, timeout: float = 60.0) -> Path:
        """Frame t's file, once it is on disk; ApiError when the video ends (or fails) before it."""
        self.start()
        with self.cond:
            self.cond.wait_for(lambda: self.written > t or self.finished or self.stop.is_set(), timeout)
            if self.written > t:
                return self.frame_file(t)
        if self.error:
            raise ApiError(404, self.error)
        if not self.finished:
            raise ApiError(503, f"{self.source}: frame {t} not decoded after {timeout:.0f} s")
        raise ApiError(404, f"{self.source}: frame {t} does not exist (the video decodes {self.written} frames)")

    def frame_size(self, timeout: float = 60.0) -> tuple[int, int]:
        self.path(0, timeout)
        return self.size

    def halt(self) -> None:
        """Stop decoding (frames already written stay; an unfinished clip decodes again later)."""
        self.stop.set()
        with self.cond:
            self.cond.notify_all()
        if self.thread is not None:
            self.thread.join(timeout=10)


class FrameCache:
    """The ``ClipFrames`` of every clip opened so far (one decoding thread per clip)."""

    def __init__(self, folder: Path, quality: int = 90) -> None:
        self.folder, self.quality = Path(folder), quality
        self.clips: dict[str, ClipFrames] = {}
        self.lock = threading.Lock()

    def get(self, key: str, source: Path, recheck: bool = False) -> ClipFrames:
        """The clip's frames; ``recheck``: decode again if the source changed since (when a clip is opened)."""
        with self.lock:
            c = self.clips.get(key)
            if c is None or (recheck and c.stamp != _stamp(source)):
                if c is not None:
                    c.halt()
                c = self.clips[key] = ClipFrames(source, self.folder / key, self.quality)
            return c

    def close(self) -> None:
        for c in list(self.clips.values()):
            c.halt()
