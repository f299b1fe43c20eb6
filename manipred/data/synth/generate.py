"""Render and write a synthetic dataset: the clips' files, the manifest and dataset.json (resumable, atomic;
the layout is in docs/SYNTH.md)."""
from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from manipred.core.contract import FINGERS
from manipred.data import glove
from manipred.data.manifest import write_dataset
from manipred.core.errors import ConfigError
from manipred.core.io import write_json, write_text
from manipred.data.synth.clip import Clip
from manipred.data.synth.plan import ClipSpec, plan_clips, seeded_rng
from manipred.data.synth.presets import DEFAULTS, VERSION, resolve


def _csv(header: list[str], data: np.ndarray, fmt: str) -> str:
    lines = [",".join(header)]
    lines += [",".join(fmt % v for v in row) for row in data]
    return "\n".join(lines) + "\n"


def clip_files(spec: ClipSpec, cfg: dict) -> dict[str, str]:
    f = {"video": f"videos/{spec.seq_id}.mp4", "forces": f"forces/{spec.seq_id}.csv",
         "boxes": f"boxes/{spec.seq_id}.csv"}
    if cfg["unit"] == "volt":
        f["forces_true"] = f"forces_true/{spec.seq_id}.csv"
    return f


def glove_log(clip: Clip, cfg: dict) -> tuple[np.ndarray, np.ndarray]:
    """(times, volts) of the raw glove log: sensor clock from 0, first video frame at spec.force_offset."""
    spec = clip.spec
    rate = cfg["rate_hz"]
    t_end = spec.force_offset + (spec.n_frames - 1) / cfg["fps"] + 0.3
    times = np.arange(int(math.ceil(t_end * rate)) + 1) / rate
    tau = times - spec.force_offset - clip.t_touch
    F = clip.forces_at(tau)
    v = glove.newtons_to_volts(F, cfg["v_in"], cfg["c1"], cfg["c2"])
    r = seeded_rng(clip.seed, spec.seq_id, 2)
    phase = r.uniform(0, 2 * np.pi, 4)
    hum = cfg["hum"] * r.uniform(0.6, 1.4) * np.sin(2 * np.pi * cfg["mains_hz"] * times[:, None] + phase)
    v = v + hum + r.normal(0, cfg["volt_noise"], v.shape)
    return times, np.clip(v, 1e-4, cfg["v_in"] * 0.999)


def render_clip(root: Path, spec: ClipSpec, cfg: dict, seed: int) -> str:
    """Render and write one clip's files (each atomically; the video last, so it marks completion)."""
    cv2.setNumThreads(1)
    root = Path(root)
    files = clip_files(spec, cfg)
    clip = Clip(spec, cfg, seed)
    vpath = root / files["video"]
    vpath.parent.mkdir(parents=True, exist_ok=True)
    tmp = vpath.parent / f".{spec.seq_id}.{os.getpid()}.tmp.mp4"
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), cfg["fps"], (cfg["width"], cfg["height"]))
    if not writer.isOpened():
        raise RuntimeError(f"{tmp}: cv2.VideoWriter (mp4v) could not be opened")
    boxes = []
    try:
        for img, box in clip.frames():
            writer.write(img)
            boxes.append(box)
        writer.release()
        cap = cv2.VideoCapture(str(tmp))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        if count != spec.n_frames:
            raise RuntimeError(f"{tmp}: wrote {spec.n_frames} frames but reads back {count}")
        write_text(root / files["boxes"], _csv(["x0", "y0", "x1", "y1"], np.array(boxes), "%.1f"))
        write_text(root / files.get("forces_true", files["forces"]), _csv(list(FINGERS), clip.forces, "%.4f"))
        if cfg["unit"] == "volt":
            times, volts = glove_log(clip, cfg)
            write_text(root / files["forces"], _csv(["time", *FINGERS], np.c_[times, volts], "%.6g"))
        os.replace(tmp, vpath)
    finally:
        if tmp.exists():
            tmp.unlink()
    return spec.seq_id


def _job(args) -> str:
    return render_clip(*args)


def _row(spec: ClipSpec, cfg: dict) -> dict:
    f = clip_files(spec, cfg)
    row = {"seq_id": spec.seq_id, "subject": spec.subject, "object": spec.object, "action": spec.action,
           "video": f["video"], "fps": repr(cfg["fps"]), "n_frames": spec.n_frames,
           "touch_frame": spec.touch_frame, "forces": f["forces"], "boxes": f["boxes"]}
    if cfg["unit"] == "volt":
        row["force_offset"] = repr(spec.force_offset)
    return row


def dataset_info(cfg: dict, seed: int) -> dict:
    volt = cfg["unit"] == "volt"
    return {"name": cfg["name"], "actions": cfg["actions"],
            "forces": {"unit": cfg["unit"], "fingers": list(FINGERS), "rate_hz": cfg["rate_hz"] if volt else None,
                       "glove": {"v_in": cfg["v_in"], "c1": cfg["c1"], "c2": cfg["c2"], "mains_hz": cfg["mains_hz"]}},
            "synth": {"generator": f"manipred.data.synth v{VERSION}", "preset": cfg["preset"], "seed": int(seed),
                      "width": cfg["width"], "height": cfg["height"],
                      "forces_true": "forces_true/{seq_id}.csv" if volt else "forces/{seq_id}.csv"}}


@dataclass
class SynthRun:
    """What one :func:`run` did: the dataset root, the clips it rendered (sorted seq_ids), how many were
    already complete and skipped, and the frames it rendered."""

    root: Path
    rendered: list[str] = field(default_factory=list)
    skipped: int = 0
    frames: int = 0


def generate(preset: str = "quickstart", out: str | Path | None = None, seed: int = 0, progress: bool = True,
             **overrides) -> Path:
    """Render a synthetic dataset under ``out`` (default ``data/synth-<preset>``) and return ``out``.

    Resumable: clips whose files are all present are not re-rendered; ``dataset.json`` and ``manifest.csv``
    are written last (atomically). Reusing an ``out`` generated with other settings raises ``ConfigError``.
    Deterministic: the same preset, overrides and seed give byte-identical manifest, forces and boxes.
    ``overrides`` are the keys of ``presets.DEFAULTS`` and ``PRESETS`` (docs/SYNTH.md says what each does).
    """
    return run(preset, out, seed, progress, **overrides).root


def run(preset: str = "quickstart", out: str | Path | None = None, seed: int = 0, progress: bool = True,
        **overrides) -> SynthRun:
    """:func:`generate`, returning a :class:`SynthRun` (root, rendered, skipped, frames)."""
    workers = int(overrides.pop("workers", DEFAULTS["workers"]))
    cfg = resolve(preset, **overrides)
    cfg.pop("workers", None)
    root = Path(out) if out is not None else Path("data") / f"synth-{preset}"
    root.mkdir(parents=True, exist_ok=True)
    settings = {"generator": VERSION, "seed": int(seed), "config": cfg}
    sj = root / "synth.json"
    if sj.is_file():
        try:
            old = json.loads(sj.read_text())
        except json.JSONDecodeError:
            old = None
        if old != json.loads(json.dumps(settings)):
            raise ConfigError(f"{root} holds a synthetic dataset made with other settings ({sj}); "
                              f"use another output directory or delete it")
    else:
        write_json(sj, settings)
    specs = plan_clips(cfg, seed)
    todo = [s for s in specs if not all((root / p).is_file() for p in clip_files(s, cfg).values())]
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"synth {preset}", unit="clip",
               disable=not progress or not sys.stderr.isatty())
    rendered = []
    jobs = [(root, s, cfg, seed) for s in todo]
    workers = max(1, min(workers, len(todo), os.cpu_count() or 1))
    ctx = None
    if workers > 1:
        # forkserver: a fork of a process that already runs torch/OpenCV thread pools can deadlock in the child
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        if ctx.get_start_method() == "forkserver":  # the server imports the renderer once; its children inherit it
            ctx.set_forkserver_preload(["manipred.data.synth.generate"])
    with ctx.Pool(workers) if ctx else contextlib.nullcontext() as pool:
        for sid in pool.imap_unordered(_job, jobs, chunksize=1) if pool else map(_job, jobs):
            rendered.append(sid)
            bar.update(1)
    bar.close()
    write_dataset(root, dataset_info(cfg, seed), [_row(s, cfg) for s in specs])
    done = set(rendered)
    return SynthRun(root=root, rendered=sorted(rendered), skipped=len(specs) - len(todo),
                    frames=sum(s.n_frames for s in specs if s.seq_id in done))
