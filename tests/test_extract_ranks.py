"""`manipred extract` in Lightning's predict loop over 2 CPU processes (DDP, gloo): the same bytes as one
process, a killed rank leaves only complete files, and a rerun does only the missing sequences."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from manipred.data import synth
from manipred.data.manifest import load_dataset
from manipred.features.cache import CropConfig, extract
from tests.conftest import REPO


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = synth.generate("tiny", tmp_path_factory.mktemp("synth") / "tiny", progress=False)
    ref = extract(load_dataset(root), "boxes", "hog", CropConfig(), tmp_path_factory.mktemp("ref"))  # 1 process
    return root, ref


def _cmd(tmp: Path, root: Path, *opts) -> list[str]:
    cfg = tmp / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": "boxes",
                                            "backbone": "hog", "cache_dir": str(tmp / "cache")},
                                   "trainer": {"accelerator": "cpu"}}))
    return [sys.executable, "-m", "manipred.apps.cli", "extract", "--config", str(cfg), *opts]


TWO = ("--trainer.devices", "2", "--trainer.strategy", "ddp")


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*.npy"))}


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
def test_two_processes_write_the_bytes_of_one(tiny, tmp_path):
    root, ref = tiny
    r = subprocess.run(_cmd(tmp_path, root, *TWO), capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    n = len(ref.paths)
    assert f"{n} feature sequences" in r.stdout and f"({n} computed now" in r.stdout
    assert r.stdout.count("feature sequences in") == 1  # rank 0 reports, the other rank only helps
    got = _files(tmp_path / "cache" / ref.folder.name)
    assert got == _files(ref.folder) and len(got) == 2 * n  # features and hand flags, byte for byte


@pytest.mark.slow
def test_a_killed_rank_leaves_complete_files_and_a_rerun_finishes(tiny, tmp_path):
    """Broken on purpose once: plan() listing every sequence, cached or not -> the rerun computed all of them
    and this failed."""
    root, ref = tiny
    proc = subprocess.Popen(_cmd(tmp_path, root, *TWO), stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                            start_new_session=True)
    folder = tmp_path / "cache" / ref.folder.name
    deadline, killed = time.time() + 300, None
    while time.time() < deadline and proc.poll() is None:
        if len(list(folder.glob("*.npy"))) >= 2 and _children(proc.pid):
            killed = _children(proc.pid)[0]  # rank 1, started by rank 0's launcher
            os.kill(killed, signal.SIGKILL)
            break
        time.sleep(0.02)
    assert killed is not None, "rank 1 should be running mid-extraction"
    try:
        proc.wait(timeout=120)  # Lightning ends the other rank when one dies
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode != 0
    before = sorted(folder.glob("*.npy"))
    assert len(before) < len(ref.paths), "the kill should land mid-extraction"
    for p in before:  # every file there is complete: the one in flight was a temp file
        assert p.read_bytes() == (ref.folder / p.name).read_bytes()
    r = subprocess.run(_cmd(tmp_path, root, *TWO), capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"({len(ref.paths) - len(before)} computed now" in r.stdout, r.stdout
    assert _files(folder) == _files(ref.folder) and not list(folder.rglob("*.tmp"))
