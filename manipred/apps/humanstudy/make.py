"""Build a human-study folder (the paper's psychophysics protocol) from a dataset.

Design (``study.json``, mirrored for the page in ``study.js``):

* Per object, ``train_per_action`` full-length **training demonstrations** per action, the same for every
  participant and never used as test segments.
* Per participant (``P01``..) and object, ``sets`` sets (several only with feedback, the paper's second study)
  of ``segments_per_participant`` **test segments**: every (action, offset) cell gets as many segments, from
  *distinct* sequences, the least-used first across sets (``repeats`` counts the repeats).
* A segment at offset ``o`` ends at its **cut frame** ``touch_frame + o`` (inclusive) and starts at frame 0 (or
  ``cut - max_frames + 1``). Objects come in random order per participant; per object the demos, then each set
  shuffled.

Frames are the models' hand patches (tracker and crop as in ``manipred.features.cache``) at ``size`` px. Each
clip is one ``segments/<id>.js`` (or ``training/``) file of JPEG data-URIs; ids are opaque hashes so the page
never shows a sequence name (which may contain the action). ``study.json``, written last, marks a complete study.
"""
from __future__ import annotations

import base64
import hashlib
import itertools
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from manipred.core import registry
from manipred.core.contract import class_name
from manipred.features.cache import CropConfig, dataset_fingerprint
from manipred.data.manifest import SequenceRecord, load_dataset, read_boxes
from manipred.core.errors import ConfigError, DataError
from manipred.core.io import write_json, write_text

PAPER_OBJECTS = ("cup", "sponge", "spoon")
PAGE_DIR = Path(__file__).with_name("page")
PAGE_FILES = ("index.html", "app.js", "study.css")
SCHEMA = 1


def demo_id(seq_id: str) -> str:
    return "d" + hashlib.sha1(f"demo|{seq_id}".encode()).hexdigest()[:12]


def _choose_objects(ds, objects: Sequence[str] | None) -> list[str]:
    if objects:
        if bad := [o for o in objects if o not in ds.objects]:
            raise DataError(f"{ds.root}: object(s) {', '.join(bad)} not in the dataset "
                            f"(it has: {', '.join(ds.objects)})")
        if len(set(objects)) != len(objects):
            raise ConfigError(f"--objects lists an object twice: {list(objects)}")
        return list(objects)
    return list(PAPER_OBJECTS if all(o in ds.objects for o in PAPER_OBJECTS) else ds.objects)


def _pick_least_used(rng: np.random.Generator, pool: list[SequenceRecord], k: int,
                     used: dict[str, int]) -> list[SequenceRecord]:
    order = [pool[i] for i in rng.permutation(len(pool))]
    chosen = sorted(order, key=lambda r: used.get(r.seq_id, 0))[:k]  # stable: random among equally used
    for r in chosen:
        used[r.seq_id] = used.get(r.seq_id, 0) + 1
    return chosen


def plan_study(ds, objects: Sequence[str] | None = None, participants: int | None = None,
               segments_per_participant: int = 40,
               offsets: Sequence[int] = (-10, 0, 10, 25), feedback: bool = False, sets: int | None = None,
               seed: int = 0, train_per_action: int = 1, max_frames: int | None = None) -> dict:
    """The design only (no frames): training demos, segments and each participant's trials."""
    offsets = [int(o) for o in offsets]
    sets = int(sets if sets is not None else (4 if feedback else 1))
    participants = int(participants if participants is not None else (5 if feedback else 18))  # the paper's
    if participants < 1:
        raise ConfigError(f"--participants must be >= 1, got {participants}")
    if sets < 1:
        raise ConfigError(f"--sets must be >= 1, got {sets}")
    if not feedback and sets != 1:
        raise ConfigError(f"--sets {sets} needs --feedback (the paper's second study); without feedback there is "
                          f"one set per object")
    if not offsets or len(set(offsets)) != len(offsets):
        raise ConfigError(f"--offsets must be distinct frame offsets, got {offsets}")
    if train_per_action < 0:
        raise ConfigError(f"--train-per-action must be >= 0, got {train_per_action}")
    if max_frames is not None and max_frames < 1:
        raise ConfigError(f"--max-frames must be >= 1, got {max_frames}")
    objects = _choose_objects(ds, objects)
    if novideo := [r for r in ds.records if r.object in objects and r.video is None]:
        raise DataError(f"{ds.root / 'manifest.csv'} row {novideo[0].row}: {novideo[0].seq_id!r} has no video "
                        f"(a human study needs the videos, not only features)")
    rng = np.random.default_rng([int(seed), 0])
    training: dict[str, list[dict]] = {}
    pools: dict[tuple[str, str, int], list[SequenceRecord]] = {}
    k_of: dict[str, int] = {}
    for obj in objects:
        actions = ds.info["actions"][obj]
        cells = len(actions) * len(offsets)
        if segments_per_participant < 1 or segments_per_participant % cells:
            raise ConfigError(f"--segments-per-participant {segments_per_participant} must be a positive multiple "
                              f"of {len(actions)} actions x {len(offsets)} offsets = {cells} for {obj!r} (every "
                              f"action and offset equally represented)")
        k = k_of[obj] = segments_per_participant // cells
        training[obj] = []
        for act in actions:
            recs = sorted((r for r in ds.records if r.object == obj and r.action == act), key=lambda r: r.seq_id)
            if len(recs) < train_per_action:
                raise DataError(f"{class_name(obj, act)}: {len(recs)} sequence(s), fewer than --train-per-action "
                                f"{train_per_action}")
            demos = [recs[i] for i in sorted(rng.choice(len(recs), train_per_action, replace=False))] \
                if train_per_action else []
            training[obj] += [{"id": demo_id(r.seq_id), "seq_id": r.seq_id, "object": obj, "action": act,
                               "n_frames": r.n_frames, "touch_frame": r.touch_frame,
                               "file": f"training/{demo_id(r.seq_id)}.js"} for r in demos]
            test = [r for r in recs if r not in demos]
            for off in offsets:
                pool = [r for r in test if r.has_touch and 0 <= r.touch_frame + off < r.n_frames]
                if len(pool) < k:
                    raise DataError(
                        f"{class_name(obj, act)} at offset {off:+d}: {len(pool)} test sequence(s) with a known touch "
                        f"frame reach frame touch{off:+d} "
                        f"(of {len(test)} after {train_per_action} training demo(s) per action); need {k} "
                        f"distinct ones per set for {segments_per_participant} segments per participant "
                        f"(lower --segments-per-participant, change --offsets or --train-per-action)")
                pools[(obj, act, off)] = pool

    segments: dict[str, dict] = {}

    def seg_for(r: SequenceRecord, off: int) -> str:
        cut = r.touch_frame + off
        start = 0 if max_frames is None else max(0, cut - max_frames + 1)
        sid = "g" + hashlib.sha1(f"{r.seq_id}|{start}|{cut}".encode()).hexdigest()[:12]
        if sid not in segments:
            segments[sid] = {"id": sid, "seq_id": r.seq_id, "subject": r.subject, "object": r.object,
                             "action": r.action, "offset": off, "touch_frame": r.touch_frame,
                             "seq_n_frames": r.n_frames, "start_frame": start,
                             "cut_frame": cut, "n_frames": cut - start + 1, "file": f"segments/{sid}.js"}
        return sid

    people, repeats = [], 0
    for p in range(participants):
        prng = np.random.default_rng([int(seed), 1 + p])
        order = [objects[i] for i in prng.permutation(len(objects))]
        trials = []
        for b, obj in enumerate(order, start=1):
            used: dict[tuple, dict[str, int]] = {}
            for s in range(1, sets + 1):
                batch = []
                for act in ds.info["actions"][obj]:
                    for off in offsets:
                        cell_used = used.setdefault((act, off), {})
                        chosen = _pick_least_used(prng, pools[(obj, act, off)], k_of[obj], cell_used)
                        repeats += sum(cell_used[r.seq_id] > 1 for r in chosen)  # shown in an earlier set
                        batch += [(r, off) for r in chosen]
                for i in prng.permutation(len(batch)):
                    r, off = batch[i]
                    sid = seg_for(r, off)
                    trials.append({"trial": len(trials) + 1, "block": b, "set": s, "segment": sid,
                                   "seq_id": r.seq_id, "object": obj, "action": r.action, "offset": off,
                                   "cut_frame": segments[sid]["cut_frame"]})
        people.append({"id": f"P{p + 1:02d}", "objects": order, "trials": trials})
    return {"objects": objects, "actions": {o: list(ds.info["actions"][o]) for o in objects},
            "training": training, "segments": dict(sorted(segments.items())), "participants": people,
            "repeats": repeats, "sets": sets}


def sequence_patches(rec: SequenceRecord, tracker, crop: CropConfig, size: int, last: int) -> list[np.ndarray]:
    """RGB ``size``×``size`` hand patches of frames ``0..last`` of ``rec``, made as the feature cache makes them.
    The tracker is causal, so stopping at ``last`` gives the same patches as tracking the whole sequence."""
    from manipred.data.video import iter_frames
    from manipred.features.tracking.crop import crop_patch, crop_side

    tracker.reset()
    hints = read_boxes(rec) if rec.boxes is not None else None
    out: list[np.ndarray] = []
    for t, frame in enumerate(itertools.islice(iter_frames(rec.video, fps=rec.fps), last + 1)):
        box = tracker.step(frame, None if hints is None else hints[t])
        out.append(crop_patch(frame, box, crop_side(box, crop.side, crop.scale, frame_shape=frame.shape), size))
    if len(out) < last + 1:
        raise DataError(f"{rec.video}: truncated at frame {len(out)} of {rec.n_frames} (manifest row {rec.row})")
    return out


def _jpeg_uri(patch_rgb: np.ndarray, quality: int) -> str:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(patch_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DataError("cannot JPEG-encode a hand patch")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _clip_js(kind: str, cid: str, payload: dict) -> str:
    return f"HS_{kind}({json.dumps(cid)}, {json.dumps(payload, separators=(',', ':'))});\n"


def read_clip(path: str | Path) -> dict:
    """The payload of a ``segments/*.js`` or ``training/*.js`` file (``frames``: JPEG data-URIs, ...)."""
    rest = Path(path).read_text().partition(", ")[2]
    return json.loads(rest.rstrip().removesuffix(");"))


def decode_frame(uri: str) -> np.ndarray:
    raw = base64.b64decode(uri.split(",", 1)[1])
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def make_study(data: str | Path, out: str | Path, objects: Sequence[str] | None = None,
               participants: int | None = None,
               segments_per_participant: int = 40, offsets: Sequence[int] = (-10, 0, 10, 25),
               feedback: bool = False, sets: int | None = None, seed: int = 0, tracker: str | dict = "camshift",
               fps: float = 15.0, size: int = 224, quality: int = 80, crop: dict | CropConfig | None = None,
               replay: bool = False, train_per_action: int = 1, max_frames: int | None = None,
               name: str | None = None, progress: bool | None = None) -> Path:
    """Write a complete study folder ``out`` (see the module docstring); returns the path of ``study.json``."""
    out = Path(out)
    if fps <= 0:
        raise ConfigError(f"--fps must be > 0, got {fps}")
    if not 8 <= int(size) <= 1024:
        raise ConfigError(f"--size must be in [8, 1024] px, got {size}")
    if not 1 <= int(quality) <= 100:
        raise ConfigError(f"--quality must be in [1, 100], got {quality}")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "study.json").is_file())):
        raise DataError(f"{out}: exists and is not a study folder (no study.json); choose a new or empty folder")
    crop = crop if isinstance(crop, CropConfig) else CropConfig(**(crop or {}))
    ds = load_dataset(data)
    design = plan_study(ds, objects, participants, segments_per_participant, offsets, feedback, sets, seed,
                        train_per_action, max_frames)
    trk = registry.build("tracker", tracker)
    if tracker == "boxes" or (isinstance(tracker, dict) and tracker.get("name") == "boxes"):
        if nob := [r for r in ds.records if r.object in design["objects"] and r.boxes is None]:
            raise DataError(f"{ds.root / 'manifest.csv'} row {nob[0].row}: --tracker boxes needs a boxes file for "
                            f"{nob[0].seq_id!r}")
    by_id = {r.seq_id: r for r in ds.records}
    demos = [d for o in design["objects"] for d in design["training"][o]]
    need: dict[str, list] = {}  # seq_id -> [(folder, JS kind, clip id, start, end)]
    for d in demos:
        need.setdefault(d["seq_id"], []).append(("training", "DEMO", d["id"], 0, d["n_frames"] - 1))
    for sid, s in design["segments"].items():
        need.setdefault(s["seq_id"], []).append(("segments", "SEGMENT", sid, s["start_frame"], s["cut_frame"]))
    wanted = {"segments": set(design["segments"]), "training": {d["id"] for d in demos}}
    from tqdm import tqdm

    show = sys.stderr.isatty() if progress is None else progress
    for seq_id in tqdm(sorted(need), desc="humanstudy patches", disable=not show, unit="seq"):
        last = max(clip[-1] for clip in need[seq_id])
        uris = [_jpeg_uri(p, int(quality)) for p in sequence_patches(by_id[seq_id], trk, crop, int(size), last)]
        for folder, kind, cid, start, end in need[seq_id]:
            payload = {"fps": float(fps), "first_frame": start, "last_frame": end, "size": int(size),
                       "frames": uris[start:end + 1]}
            write_text(out / folder / f"{cid}.js", _clip_js(kind, cid, payload))
    for folder, ids in wanted.items():  # a re-made study: drop clips the new design does not use
        for f in (out / folder).glob("*.js"):
            if f.stem not in ids:
                f.unlink()

    settings = {"objects": design["objects"], "participants": len(design["participants"]),
                "segments_per_participant": segments_per_participant, "offsets": [int(o) for o in offsets],
                "feedback": bool(feedback), "sets": design["sets"], "seed": int(seed), "tracker": tracker,
                "crop": asdict(crop), "fps": float(fps), "size": int(size), "quality": int(quality),
                "replay": bool(replay), "train_per_action": int(train_per_action), "max_frames": max_frames}
    body = {"settings": settings, "actions": design["actions"], "training": design["training"],
            "segments": design["segments"], "participants": design["participants"]}
    fingerprint, ds_name = dataset_fingerprint(ds), ds.info.get("name", ds.root.name)
    study_id = hashlib.sha1(json.dumps({**body, "dataset": fingerprint}, sort_keys=True,
                                       default=str).encode()).hexdigest()[:16]
    study = {"schema": SCHEMA, "kind": "manipred-humanstudy", "study_id": study_id,
             "name": name or f"{ds_name} human study",
             "dataset": {"root": str(ds.root), "name": ds_name, "fingerprint": fingerprint},
             "repeats": design["repeats"], **body}
    for f in PAGE_FILES:
        write_text(out / f, (PAGE_DIR / f).read_text())
    write_text(out / "study.js", "window.HS_STUDY = " + json.dumps(study, separators=(",", ":")) + ";\n")
    write_json(out / "study.json", study)
    return out / "study.json"


def load_study(folder: str | Path) -> dict:
    path = Path(folder) / "study.json"
    if not path.is_file():
        raise DataError(f"{path}: missing (not a study folder; make one with 'manipred humanstudy make')")
    try:
        study = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: not valid JSON ({e})") from None
    if study.get("kind") != "manipred-humanstudy" or study.get("schema") != SCHEMA:
        raise DataError(f"{path}: not a manipred human study (schema {SCHEMA})")
    return study
