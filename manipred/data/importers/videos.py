"""``manipred import videos DIR --out ROOT``: a folder of clips as a dataset, labelled from the file names
(``--pattern``) or a CSV (``--labels``). Each video is decoded once (``n_frames`` is what decodes; a variable
frame rate is reported and its mean written), then linked or copied into ``ROOT/videos/``; box files from other
tools are converted (``manipred.data.boxes``). Options and refusals: docs/DATA.md.
"""
from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

from manipred.data.boxes import BOX_FORMATS, convert_box_file
from manipred.data.manifest import COLUMNS
from manipred.data.video import VideoInfo, _open_capture
from manipred.core.errors import ConfigError, DataError
from manipred.data.importers.common import (declared_actions, finish, parser, read_labels, refuse_or_report,
                                            safe_name, staged)

VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")
FIELDS = ("subject", "object", "action", "rep", "split", "touch_frame", "seq_id")
KINDS = {"unreadable": "unreadable", "pattern": "not matching the pattern", "duplicate": "duplicate id",
         "labels": "bad labels row"}


def probe_video(path: Path, vfr_tolerance: float = 0.2) -> VideoInfo:
    """Decode every frame once (grab only): the decodable frame count, the container's rate, and whether
    the frame intervals (``CAP_PROP_POS_MSEC``, sorted: decoders may report them out of order) vary: more
    than 1 % of them more than ``vfr_tolerance`` off the median is a variable frame rate."""
    cap = _open_capture(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        times = []
        while cap.grab():
            times.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)))
    finally:
        cap.release()
    if not times:
        raise DataError(f"{path}: no decodable frames (the video is empty or damaged)")
    rate, vfr = rate_of(times, fps, vfr_tolerance)
    return VideoInfo(path, len(times), rate, w, h, vfr=vfr)


def rate_of(times_ms: list[float], container_fps: float, tol: float = 0.2) -> tuple[float, str]:
    """(frames per second, variable-frame-rate description or "") from per-frame timestamps."""
    t = np.sort(np.asarray(times_ms, dtype=np.float64))
    ok = np.isfinite(container_fps) and 0.1 < container_fps < 1000
    d = np.diff(t)
    med = float(np.median(d)) if t.size >= 3 else 0.0
    if med <= 0 or not np.isfinite(t).all() or t[-1] <= t[0]:
        return (float(container_fps) if ok else 30.0), ""
    off = np.abs(d - med) > tol * med
    mean_rate = 1000.0 * (t.size - 1) / (t[-1] - t[0])
    if off.mean() > 0.01:
        return float(mean_rate), (f"variable frame rate: frame intervals {d.min():.1f}-{d.max():.1f} ms "
                                  f"(median {med:.1f} ms, {int(off.sum())} of {d.size} more than "
                                  f"{100 * tol:.0f} % off); fps written as the mean rate {mean_rate:.2f}")
    return (float(container_fps) if ok else float(mean_rate)), ""


def compile_pattern(pattern: str) -> re.Pattern:
    """``{field}`` placeholders -> named groups (one path component each), the rest literal."""
    parts, pos, seen = [], 0, set()
    for m in re.finditer(r"\{([^{}]*)\}", pattern):
        parts.append(re.escape(pattern[pos:m.start()]))
        name = m.group(1)
        if name == "*":
            parts.append(r"[^/]*?")
        elif name not in FIELDS:
            raise ConfigError(f"--pattern {pattern!r}: unknown field {{{name}}} (known: "
                              f"{', '.join('{' + f + '}' for f in FIELDS)}, {{*}})")
        elif name in seen:
            raise ConfigError(f"--pattern {pattern!r}: field {{{name}}} appears twice")
        else:
            seen.add(name)
            parts.append(f"(?P<{name}>[^/]+?)")
        pos = m.end()
    parts.append(re.escape(pattern[pos:]))
    missing = [f for f in ("object", "action") if f not in seen]
    if missing:
        raise ConfigError(f"--pattern {pattern!r}: needs the field(s) {', '.join('{' + f + '}' for f in missing)}")
    return re.compile("".join(parts) + r"\Z")


def _candidates(folder: Path, pattern: str | None) -> list[Path]:
    ext = Path(pattern).suffix.lower() if pattern and "{" not in Path(pattern).suffix else ""
    exts = set(VIDEO_EXTS) | ({ext} if ext else set())
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in exts
                  and not any(part.startswith(".") for part in p.relative_to(folder).parts))


def _from_pattern(folder: Path, pattern: str, bad: list[tuple[str, str]]) -> list[dict]:
    rx = compile_pattern(pattern)
    rows = []
    for p in _candidates(folder, pattern):
        rel = p.relative_to(folder).as_posix()
        m = rx.match(rel)
        if m is None:
            bad.append(("pattern", f"{p}: name does not match --pattern {pattern!r}"))
        else:
            rows.append({"_src": p, "_rel": rel, **{k: v for k, v in m.groupdict().items() if k != "rep" and v}})
    return rows


def _from_labels(folder: Path, labels: Path, bad: list[tuple[str, str]]) -> list[dict]:
    header, table = read_labels(labels)
    col = "video" if "video" in header else "file" if "file" in header else None
    if col is None:
        raise DataError(f"{labels}: needs a 'video' column (file paths relative to {folder})")
    unknown = [h for h in header if h not in (*COLUMNS, "file")]
    if unknown:
        raise DataError(f"{labels}: unknown column(s) {', '.join(unknown)} (known: video, {', '.join(COLUMNS)})")
    rows = []
    for i, r in enumerate(table, start=1):
        rel = r.pop(col)
        r.pop("video", None)
        missing = [k for k in ("object", "action") if not r.get(k)]
        gone = [k for k in ("forces", "boxes") if r.get(k) and not (folder / r[k]).is_file()]
        if not rel or missing:
            bad.append(("labels", f"{labels} row {i}: empty {'video' if not rel else ', '.join(missing)}"))
        elif not (folder / rel).is_file():
            bad.append(("unreadable", f"{labels} row {i}: {folder / rel}: file does not exist"))
        elif gone:
            bad.append(("labels", f"{labels} row {i}: {folder / r[gone[0]]}: {gone[0]} file does not exist"))
        else:
            rows.append({"_src": folder / rel, "_rel": Path(rel).as_posix(), **{k: v for k, v in r.items() if v}})
    return rows


def import_videos(folder: str | Path, out: str | Path, pattern: str | None = None, labels: str | None = None,
                  copy: bool = False, boxes: str | None = None, box_format: str = "xyxy",
                  box_normalised: bool = False, skip_bad: bool = False, force: bool = False,
                  name: str | None = None, log=None) -> dict:
    folder, out = Path(folder), Path(out)
    log = log or sys.stdout
    if (pattern is None) == (labels is None):
        raise ConfigError("manipred import videos: give exactly one of --pattern and --labels")
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder")
    if box_format not in BOX_FORMATS:
        raise ConfigError(f"--box-format {box_format!r}: expected one of {', '.join(BOX_FORMATS)}")
    bad: list[tuple[str, str]] = []
    found = _from_pattern(folder, pattern, bad) if pattern else _from_labels(folder, Path(labels), bad)
    rows, seen, notes = [], {}, []
    for r in found:
        sid = r.pop("seq_id", None) or safe_name(str(Path(r["_rel"]).with_suffix("")).replace("/", "_"))
        if sid in seen:
            bad.append(("duplicate", f"{r['_src']}: duplicate id {sid!r} (also {seen[sid]})"))
            continue
        try:
            pr = probe_video(r["_src"])
        except DataError as e:
            bad.append(("unreadable", str(e)))
            continue
        if "n_frames" in r and str(r["n_frames"]) != str(pr.n_frames):
            bad.append(("labels", f"{r['_src']}: labels give n_frames={r['n_frames']}, {pr.n_frames} frames decode"))
            continue
        seen[sid] = r["_src"]
        if pr.vfr:
            notes.append(f"{r['_src']}: {pr.vfr}")
        rows.append({**r, "seq_id": sid, "subject": r.get("subject") or "unknown", "n_frames": pr.n_frames,
                     "fps": r.get("fps") or round(pr.fps, 4), "touch_frame": r.get("touch_frame", ""),
                     "_probe": pr})
    summary = refuse_or_report(bad, KINDS, len(rows), skip_bad)
    for line in notes:
        print(line, file=log)
    n_boxes = 0
    with staged(out, force) as tmp:
        for r in rows:
            src, rel, pr = r.pop("_src"), r.pop("_rel"), r.pop("_probe")
            _bring(src, tmp / "videos" / rel, copy)
            r["video"] = f"videos/{rel}"
            if r.get("forces"):  # a labels column, relative to the folder: brought along like the video
                _bring(folder / r["forces"], tmp / "forces" / Path(r["forces"]).name, copy)
                r["forces"] = f"forces/{Path(r['forces']).name}"
            bsrc = _box_source(r, folder, boxes, rel)
            if bsrc is not None:
                rb = f"boxes/{Path(rel).with_suffix('.csv').as_posix()}"
                convert_box_file(bsrc, tmp / rb, pr.n_frames, box_format, box_normalised, pr.width, pr.height)
                r["boxes"], n_boxes = rb, n_boxes + 1
        info = {"name": name or folder.resolve().name, "actions": declared_actions(rows),
                "source": {"format": "videos", "folder": str(folder.resolve())}}
        finish(tmp, info, rows, out)
    s = {"imported": len(rows), "skipped": len(bad), "vfr": len(notes), "boxes": n_boxes,
         "objects": len(info["actions"]), "classes": sum(len(v) for v in info["actions"].values())}
    print(f"wrote {out}: {len(rows)} videos ({'copied' if copy else 'linked'}), {s['objects']} object(s), "
          f"{s['classes']} class(es), {len({r['subject'] for r in rows})} subject(s), box files for {n_boxes}; "
          f"skipped {len(bad)}{' (' + summary + ')' if summary else ''}; variable frame rate: {len(notes)}",
          file=log)
    return s


def _bring(src: Path, dst: Path, copy: bool) -> None:
    """Copy ``src`` to ``dst``, or link it there (absolute link)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if copy:
        shutil.copy2(src, dst)
    else:
        dst.symlink_to(src.resolve())


def _box_source(r: dict, folder: Path, boxes: str | None, rel: str) -> Path | None:
    """The labels row's box file, else the one named like the video in ``--boxes`` (.csv or .txt), if any."""
    if r.get("boxes"):
        return folder / r.pop("boxes")
    found = [Path(boxes) / Path(rel).with_suffix(ext) for ext in (".csv", ".txt")] if boxes is not None else []
    return next((p for p in found if p.is_file()), None)


def main(argv: list[str]) -> int:
    p = parser("videos", "Import a folder of clips: probe each, write dataset.json + manifest.csv, link or copy.",
               "files")
    p.add_argument("folder", help="folder of video files (searched recursively)")
    p.add_argument("--pattern", default=None, help='file names, e.g. "{subject}_{object}_{action}_{rep}.mp4"')
    p.add_argument("--labels", default=None, help="CSV: a video column (path relative to the folder), manifest columns")
    p.add_argument("--copy", action="store_true", help="copy the videos (default: symbolic links)")
    p.add_argument("--boxes", default=None, help="folder of box files, one per video with its name (.csv/.txt)")
    p.add_argument("--box-format", default="xyxy", help=f"box columns: {', '.join(BOX_FORMATS)}")
    p.add_argument("--box-normalised", action="store_true", help="box coordinates are fractions of width/height")
    a = p.parse_args(argv)
    import_videos(a.folder, a.out, a.pattern, a.labels, a.copy, a.boxes, a.box_format, a.box_normalised,
                  a.skip_bad, a.force, a.name)
    return 0
