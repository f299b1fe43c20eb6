"""The annotation page's server: the files of ``page/`` and a small JSON API over one dataset root.

GET  /api/dataset            name, declared actions, every clip's labels and what is missing, where to resume
GET  /api/clip?seq=ID        frame size, the clip's boxes per frame, and why frames or boxes cannot be shown
GET  /api/frame?seq=ID&t=N   frame N as JPEG (decoded once into ROOT/.annotate/frames, see ``frames``)
POST /api/save               {seq_id, touch_frame, action, boxes: {frame: [x0, y0, x1, y1] | null}}
POST /api/state              {seq_id, frame}: the last frame viewed (ROOT/.annotate/state.json)
"""
from __future__ import annotations

import json
from pathlib import Path

from manipred.apps.annotate.frames import FrameCache
from manipred.apps.annotate.store import Clip, Store, safe_name
from manipred.core.errors import DataError
from manipred.apps.webpage import serve as page
from manipred.apps.webpage.serve import ApiError, Reply

PAGE = Path(__file__).resolve().parent / "page"


class AnnotateApi:
    def __init__(self, root: str | Path, quality: int = 90) -> None:
        self.store = Store(root)
        self.frames = FrameCache(self.store.root / ".annotate" / "frames", quality)

    def _frames(self, clip: Clip, recheck: bool = False):
        video = self.store.path_of(clip, "video")
        if video is None:
            raise ApiError(404, f"{clip.seq_id}: no video in manifest.csv (features only)")
        return self.frames.get(safe_name(clip.seq_id), video, recheck)

    def frame_size(self, clip: Clip) -> tuple[int, int]:
        return self._frames(clip).frame_size()

    def handle(self, method: str, path: str, query: dict, body: bytes | None) -> Reply:
        route = {("GET", "/api/dataset"): self.dataset, ("GET", "/api/clip"): self.clip,
                 ("GET", "/api/frame"): self.frame,
                 ("POST", "/api/save"): lambda payload: Reply.json(self.store.save(payload, self.frame_size)),
                 ("POST", "/api/state"): lambda payload: Reply.json(self.store.save_state(payload))}.get((method, path))
        if route is None:
            raise ApiError(404, f"{method} {path}: no such endpoint")
        try:
            if method == "POST":
                try:
                    payload = json.loads(body.decode("utf-8"))
                except (UnicodeDecodeError, json.JSONDecodeError) as e:
                    raise ApiError(400, f"payload: not JSON ({e})") from None
                return route(payload)
            return route(query)
        except DataError as e:  # a dataset file was edited into a shape the page cannot use
            raise ApiError(500, str(e)) from None

    def dataset(self, query: dict) -> Reply:
        clips = self.store.clips()
        info = self.store.info
        return Reply.json({"root": str(self.store.root), "name": info.get("name") or self.store.root.name,
                           "actions": info["actions"], "clips": [self.store.summary(c) for c in clips.values()],
                           "resume": self.store.resume(clips)})

    def clip(self, query: dict) -> Reply:
        clip = self.store.clip(query.get("seq", ""), 404)
        boxes, box_error = self.store.boxes(clip)
        out = {"seq_id": clip.seq_id, "n_frames": clip.n_frames, "boxes": boxes, "box_error": box_error,
               "width": None, "height": None, "frames_version": None, "video_error": None}
        try:
            frames = self._frames(clip, recheck=True)
            out["width"], out["height"] = frames.frame_size()
            out["frames_version"] = frames.version
        except ApiError as e:
            out["video_error"] = e.message
        return Reply.json(out)

    def frame(self, query: dict) -> Reply:
        clip = self.store.clip(query.get("seq", ""), 404)
        try:
            t = int(query.get("t", ""))
        except ValueError:
            raise ApiError(400, f"t={query.get('t')!r}: not a frame number") from None
        if not 0 <= t < clip.n_frames:
            raise ApiError(404, f"frame {t}: not a frame of {clip.seq_id} (0..{clip.n_frames - 1})")
        path = self._frames(clip).path(t)
        # the URL carries the source's version (&v=), so a frame may stay in the browser's cache
        return Reply(path.read_bytes(), "image/jpeg", headers={"Cache-Control": "private, max-age=86400"})

    def close(self) -> None:
        self.frames.close()


def make_server(root: str | Path, port: int = 8000, host: str = "127.0.0.1", quiet: bool = False,
                quality: int = 90):
    """The annotation server for dataset ``root`` (``port=0``: any free port); ``srv.api`` is the ``AnnotateApi``.
    It logs failed requests only (a scrub through a clip is hundreds of frame requests)."""
    return page.make_server(PAGE, port, host=host, quiet=quiet, api=AnnotateApi(root, quality), log_ok=False)
