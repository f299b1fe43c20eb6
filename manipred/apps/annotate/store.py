"""What the annotation page reads and writes: ``manifest.csv``, the box files (``boxfile``) and
``ROOT/.annotate/state.json`` (where the annotator stopped).

The manifest is read with the ``csv`` module, not the strict loader: an empty ``touch_frame`` or ``action`` is a
label still missing, not an error. A save rewrites it atomically from a fresh read, changing only the saved
row's ``touch_frame``, ``action`` and ``boxes``.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import re
import threading
from dataclasses import dataclass
from pathlib import Path

from manipred.apps.annotate.boxfile import BoxFile, fmt_coord
from manipred.core.errors import DataError
from manipred.core.io import atomic_path, write_text
from manipred.data.reads import read_text
from manipred.apps.webpage.serve import ApiError

PAYLOAD = ("seq_id", "touch_frame", "action", "boxes")


@dataclass
class Clip:
    seq_id: str
    row: dict
    n_frames: int

    def value(self, column: str) -> str:
        return (self.row.get(column) or "").strip()

    def touch(self) -> int | None:
        """The touching frame, or None: empty (unknown), or not a frame of the clip (shown as missing)."""
        v = self.value("touch_frame")
        return int(v) if v.isdigit() and int(v) < self.n_frames else None

    def missing(self) -> list[str]:
        return [c for c, known in (("touch_frame", self.touch() is not None), ("action", self.value("action")))
                if not known]


def read_manifest(path: Path) -> tuple[list[str], list[list[str]], str]:
    """Header, rows (lists of strings, padded to the header) and line ending of a manifest.csv."""
    text = read_text(path, missing="missing (the annotation page edits a dataset's manifest.csv)")
    rows = [r for r in csv.reader(io.StringIO(text, newline="")) if r]
    if not rows:
        raise DataError(f"{path}: empty file (expected a header and one row per sequence)")
    header = [h.strip() for h in rows[0]]
    need = [c for c in ("seq_id", "object", "n_frames") if c not in header]  # action, touch_frame: added on save
    if need:
        raise DataError(f"{path}: missing column(s) {', '.join(need)}")
    body = []
    for i, r in enumerate(rows[1:], start=1):
        if len(r) > len(header):
            raise DataError(f"{path} row {i}: {len(r)} values but the header has {len(header)} columns")
        body.append(r + [""] * (len(header) - len(r)))
    return header, body, "\r\n" if "\r\n" in text.split("\n", 1)[0] + "\n" else "\n"


def ensure_column(header: list[str], rows: list[list[str]], name: str) -> int:
    """The index of column ``name``, added (empty in every row: unknown so far) if the manifest has none."""
    if name not in header:
        header.append(name)
        for r in rows:
            r.append("")
    return header.index(name)


def write_manifest(path: Path, header: list[str], rows: list[list[str]], newline: str = "\n") -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=newline)
    w.writerow(header)
    w.writerows(rows)
    write_text(path, buf.getvalue())


def safe_name(seq_id: str) -> str:
    """A file name for a sequence id (ids may hold characters a file name cannot)."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", seq_id).strip("._") or "seq"
    if name != seq_id:
        name += "-" + hashlib.sha1(seq_id.encode()).hexdigest()[:8]
    return name


class Store:
    """One dataset root: the manifest, declared actions, box files and the resume state."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: dataset root is not a directory")
        self.manifest, self.state_path = self.root / "manifest.csv", self.root / ".annotate" / "state.json"
        self.lock = threading.Lock()
        read_manifest(self.manifest)
        self.info = self._read_info()
        self.clips()  # fail now (one line) on a manifest the page cannot show

    def _read_info(self) -> dict:
        path = self.root / "dataset.json"
        try:
            info = json.loads(read_text(path, missing="missing (it declares the actions the page offers)"))
        except json.JSONDecodeError as e:
            raise DataError(f"{path}: cannot read ({e})") from None
        acts = info.get("actions") if isinstance(info, dict) else None
        if not isinstance(acts, dict) or not all(isinstance(v, list) for v in acts.values()):
            raise DataError(f"{path}: field 'actions' must map each object to a list of actions")
        return info

    def clips(self) -> dict[str, Clip]:
        header, rows, _ = read_manifest(self.manifest)
        out: dict[str, Clip] = {}
        for i, r in enumerate(rows, start=1):
            row = dict(zip(header, r))
            sid = row["seq_id"].strip()
            where = f"{self.manifest} row {i}"
            if not sid:
                raise DataError(f"{where} field seq_id: empty")
            if sid in out:
                raise DataError(f"{where} field seq_id: duplicate {sid!r}")
            try:
                n = int(row["n_frames"])
            except ValueError:
                raise DataError(f"{where} field n_frames: {row['n_frames']!r} is not an integer") from None
            if n <= 0:
                raise DataError(f"{where} field n_frames: {n} (must be > 0)")
            out[sid] = Clip(sid, row, n)
        return out

    def clip(self, seq_id: str, status: int = 400) -> Clip:
        c = self.clips().get(seq_id) if isinstance(seq_id, str) else None
        if c is None:
            raise ApiError(status, f"seq_id {seq_id!r}: not in {self.manifest.name}")
        return c

    def path_of(self, clip: Clip, column: str) -> Path | None:
        return self.root / clip.value(column) if clip.value(column) else None

    def boxes(self, clip: Clip) -> tuple[list | None, str | None]:
        """The clip's per-frame boxes (None per frame without one) and, if they cannot be edited, why."""
        path = self.path_of(clip, "boxes")
        if path is None or not path.is_file():
            return [None] * clip.n_frames, None
        try:
            return BoxFile.read(path, clip.n_frames).boxes, None
        except DataError as e:
            return None, str(e)

    def summary(self, clip: Clip) -> dict:
        return {"seq_id": clip.seq_id, "subject": clip.row.get("subject", ""), "object": clip.row.get("object", ""),
                "action": clip.value("action"), "n_frames": clip.n_frames, "touch_frame": clip.touch(),
                "missing": clip.missing(), "video": clip.value("video"), "boxes": clip.value("boxes")}

    def state(self) -> dict:
        try:
            s = json.loads(self.state_path.read_text())
        except (OSError, ValueError):
            s = None
        s = s if isinstance(s, dict) else {}
        return {"last_seq_id": s.get("last_seq_id"),
                "frames": {k: v for k, v in (s.get("frames") or {}).items() if isinstance(v, int)}}

    def resume(self, clips: dict[str, Clip]) -> dict:
        """Where to start: the last clip viewed if it still misses labels, else the first clip that does
        (each at its last frame viewed), else the last clip viewed, else the first."""
        st = self.state()
        last = st["last_seq_id"] if st["last_seq_id"] in clips else None
        missing = [c for c in clips.values() if c.missing()]
        pick = (clips[last] if last and clips[last].missing() else (missing[0] if missing else None)) \
            or (clips[last] if last else next(iter(clips.values()), None))
        if pick is None:
            return {"seq_id": None, "frame": 0}
        return {"seq_id": pick.seq_id, "frame": min(max(st["frames"].get(pick.seq_id, 0), 0), pick.n_frames - 1)}

    def save_state(self, payload) -> dict:
        if not isinstance(payload, dict):
            raise ApiError(400, "payload: not a JSON object")
        clip = self.clip(str(payload.get("seq_id", "")))
        frame = payload.get("frame")
        if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame < clip.n_frames:
            raise ApiError(400, f"frame {frame!r}: not a frame of {clip.seq_id} (0..{clip.n_frames - 1})")
        with self.lock:
            st = self.state()
            st["last_seq_id"], st["frames"][clip.seq_id] = clip.seq_id, frame
            write_text(self.state_path, json.dumps({"schema": 1, **st}, indent=1) + "\n")
        return {"ok": True}

    def save(self, payload, frame_size) -> dict:
        """Validate a save from the page and write it; ``frame_size(clip) -> (width, height)`` (for boxes).
        Raises ``ApiError(400, one line)`` for a bad payload, before anything is written."""
        if not isinstance(payload, dict):
            raise ApiError(400, "payload: not a JSON object")
        if unknown := [k for k in payload if k not in PAYLOAD]:
            raise ApiError(400, f"payload: unknown field {unknown[0]!r} (known: {', '.join(PAYLOAD)})")
        with self.lock:  # one save at a time, each from a fresh read of the files
            header, rows, newline = read_manifest(self.manifest)
            clip = self.clip(payload.get("seq_id"))
            touch = self._touch(payload.get("touch_frame"), clip)
            action = self._action(payload.get("action"), clip)
            edits = self._boxes(payload.get("boxes"), clip, frame_size)
            row = rows[[r[header.index("seq_id")].strip() for r in rows].index(clip.seq_id)]
            row[ensure_column(header, rows, "action")] = action
            row[ensure_column(header, rows, "touch_frame")] = "" if touch is None else str(touch)
            box_path, before = None, None
            try:  # the box file first (a manifest naming a box file that is not there would be worse)
                if edits:
                    box_path, before = self._write_boxes(clip, edits, header, rows, row)
                write_manifest(self.manifest, header, rows, newline)
            except OSError as e:
                if box_path is not None:  # put the box file back as it was
                    if before is None:
                        box_path.unlink()
                    else:
                        with atomic_path(box_path) as tmp:
                            tmp.write_bytes(before)
                raise ApiError(500, f"{e.filename or self.manifest}: cannot write ({e.strerror or e}); "
                                    f"nothing was changed") from None
        return self.summary(self.clips()[clip.seq_id])

    @staticmethod
    def _touch(v, clip: Clip) -> int | None:
        if v is None or v == "":
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise ApiError(400, f"touch_frame {v!r}: not an integer frame (or empty for unknown)")
        if not 0 <= v < clip.n_frames:
            raise ApiError(400, f"touch_frame {v}: outside the clip {clip.seq_id} (frames 0..{clip.n_frames - 1})")
        return v

    def _action(self, v, clip: Clip) -> str:
        obj = clip.value("object")
        declared = self.info["actions"].get(obj)
        if declared is None:
            raise ApiError(400, f"object {obj!r} of {clip.seq_id}: not declared in dataset.json "
                                f"(objects: {', '.join(self.info['actions'])})")
        if v in (None, "") and not clip.value("action"):
            return ""  # still unknown: the rest of the save goes through
        if not isinstance(v, str) or v not in declared:
            raise ApiError(400, f"action {v!r}: not among {obj}'s declared actions ({', '.join(declared)})")
        return v

    def _boxes(self, v, clip: Clip, frame_size) -> dict[int, list[float] | None]:
        if v in (None, {}):
            return {}
        if not isinstance(v, dict):
            raise ApiError(400, "boxes: expected {frame: [x0, y0, x1, y1] or null}")
        w = h = None
        edits = {}
        for k, b in v.items():
            t = int(k) if isinstance(k, str) and re.fullmatch(r"\d+", k) else None
            if t is None or t >= clip.n_frames:
                raise ApiError(400, f"boxes frame {k!r}: not a frame of {clip.seq_id} (0..{clip.n_frames - 1})")
            if b is None:
                edits[t] = None
                continue
            ok = isinstance(b, list) and len(b) == 4 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in b)
            if not ok:
                raise ApiError(400, f"boxes frame {t}: {json.dumps(b)[:60]} is not 4 finite numbers x0, y0, x1, y1")
            if w is None:
                w, h = frame_size(clip)
            x0, y0, x1, y1 = (float(x) for x in b)
            if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
                raise ApiError(400, f"boxes frame {t}: [{', '.join(map(fmt_coord, (x0, y0, x1, y1)))}] not inside "
                                    f"the {w}x{h} frame (need 0 <= x0 < x1 <= {w}, 0 <= y0 < y1 <= {h})")
            edits[t] = [x0, y0, x1, y1]
        return edits

    def _write_boxes(self, clip: Clip, edits: dict, header: list[str], rows: list[list[str]],
                     row: list[str]) -> tuple[Path, bytes | None]:
        """Write the edited box file; return its path and its bytes before (None: it is new)."""
        path = self.path_of(clip, "boxes")
        before = None
        if path is not None and path.is_file():
            try:
                boxes = BoxFile.read(path, clip.n_frames)
            except DataError as e:
                raise ApiError(400, str(e)) from None
            before = path.read_bytes()
        else:
            if path is None:
                rel = f"boxes/{safe_name(clip.seq_id)}.csv"
                path = self.root / rel
                if path.exists():
                    raise ApiError(400, f"{path}: exists but row {clip.seq_id}'s boxes column does not name it "
                                        f"(name it there, or move the file)")
                row[ensure_column(header, rows, "boxes")] = rel
            boxes = BoxFile(clip.n_frames)
        for t, b in edits.items():
            boxes.boxes[t] = b
        boxes.write(path)
        return path, before
