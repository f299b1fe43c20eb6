"""Feature cache: content keys, warm cache = zero forwards, resume after kill -9, atomic files."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from manipred.data import synth
from manipred.features.cache import CropConfig, extract
from manipred.data.manifest import load_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synth.generate("tiny", tmp_path_factory.mktemp("synth") / "tiny", progress=False)


def test_warm_cache_runs_no_backbone_and_keys_change(tiny, tmp_path):
    ds = load_dataset(tiny)
    cold = extract(ds, "boxes", "hog", CropConfig(), tmp_path / "c")
    assert cold.computed == len(ds.records) and cold.forwards == sum(r.n_frames for r in ds.records)
    warm = extract(ds, "boxes", "hog", CropConfig(), tmp_path / "c")
    assert warm.computed == 0 and warm.forwards == 0 and warm.folder == cold.folder
    x = np.load(next(iter(warm.paths.values())), mmap_mode="r")
    assert x.ndim == 2 and x.shape[1] == 1764 and np.isfinite(x).all()
    keys = {extract(ds, "boxes", {"name": "hog", "bins": 12}, CropConfig(), tmp_path / "c").folder,
            extract(ds, "boxes", "hog", CropConfig(scale=2.0), tmp_path / "c").folder,
            extract(ds, {"name": "camshift"}, "hog", CropConfig(), tmp_path / "c").folder, cold.folder}
    assert len(keys) == 4, "tracker, backbone and crop settings must each change the cache key"
    half = extract(ds, "boxes", "hog", CropConfig(), tmp_path / "c", dtype="float16")
    assert np.load(next(iter(half.paths.values()))).dtype == np.float16 and half.folder not in keys


@pytest.mark.slow
def test_extract_killed_midway_resumes_without_redoing(tiny, tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"data": {"dataset": {"name": "manifest", "root": str(tiny)},
                                            "tracker": "camshift", "backbone": {"name": "hog", "input_size": 128},
                                            "cache_dir": str(tmp_path / "cache")}}))
    cmd = [sys.executable, "-m", "manipred.apps.cli", "extract", "--config", str(cfg)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    n_total = len(load_dataset(tiny).records)
    deadline = time.time() + 120
    while time.time() < deadline:
        done = list((tmp_path / "cache").glob("*/*.npy"))
        if len(done) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name for p in (tmp_path / "cache").glob("*/*.npy")}
    assert 3 <= len(before) < n_total, "the kill should land mid-extraction"
    for p in (tmp_path / "cache").glob("*/*.npy"):
        np.load(p)  # every finished file is complete
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    computed = int(out.stdout.split("(")[1].split()[0])
    assert computed == n_total - len(before), out.stdout  # finished sequences are not redone
    assert not list((tmp_path / "cache").glob("*/.*.tmp")), "no temp files left behind"


@pytest.mark.slow
def test_object_shards_fill_the_same_cache(tmp_path):
    root = synth.generate("tiny", tmp_path / "d", progress=False, objects=["cup", "sponge"], subjects=2, reps=1)
    ds = load_dataset(root)
    cup = load_dataset(root)
    cup.records = [r for r in cup.records if r.object == "cup"]
    shard = extract(cup, "boxes", "hog", CropConfig(), tmp_path / "c")
    full = extract(ds, "boxes", "hog", CropConfig(), tmp_path / "c")
    assert full.folder == shard.folder and full.computed == len(ds.records) - len(cup.records) > 0
    video = next(r.video for r in ds.records if r.object == "sponge")
    video.write_bytes(video.read_bytes() + b"\\0")  # a changed video is recomputed, and only it
    again = extract(load_dataset(root), "boxes", "hog", CropConfig(), tmp_path / "c")
    assert again.computed == 1
