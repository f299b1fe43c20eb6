"""The synthetic benchmark generator (manipred.data.synth): presets, layout, determinism, resume, glove volts."""
from __future__ import annotations

import filecmp
import shutil
from collections import Counter

import cv2
import numpy as np
import pytest
from scipy.signal import find_peaks

from manipred.core.contract import FINGERS
from manipred.data import synth
from manipred.data import glove
from manipred.data.manifest import load_dataset, read_boxes, read_forces
from manipred.core.errors import ConfigError
from manipred.data.synth import actions
from manipred.data.synth.clip import Clip
from manipred.data.synth.plan import plan_clips

SMALL = dict(subjects=2, reps=1, width=96, height=72, frames=(24, 30))  # 10 clips per object


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "tiny"
    return synth.generate("tiny", root, seed=0, progress=False)


@pytest.fixture(scope="module")
def haf(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "haf"
    return synth.generate("haf", root, seed=3, progress=False, objects=["fork"], **SMALL)


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file() and p.suffix in (".csv", ".json"))


def test_preset_definitions_count_and_label():
    mad = synth.plan("mad")
    assert len(mad) == 625
    per = Counter((s.object, s.action) for s in mad)
    assert set(per) == {(o, a) for o, acts in actions.MAD_ACTIONS.items() for a in acts}
    assert set(per.values()) == {25} and ("knife", "poke a hole") in per
    haf = synth.plan("haf")
    assert len(haf) == 500 and len({s.subject for s in haf}) == 5
    assert {o for o, _ in Counter((s.object, s.action) for s in haf)} == {"cup", "fork", "knife", "sponge"}
    assert len({s.seq_id for s in mad}) == 625
    for specs in (mad, haf, synth.plan("quickstart"), synth.plan("tiny")):
        for s in specs:  # the touching point lies strictly inside every clip, with room after it
            assert 0 < s.touch_frame < s.n_frames - 1
    assert len(synth.plan("quickstart")) == 60


def test_bad_names_are_config_errors():
    with pytest.raises(ConfigError, match="valid: quickstart, tiny, mad, haf"):
        synth.plan("huge")
    with pytest.raises(ConfigError, match="valid: .*reps"):
        synth.plan("tiny", repetitions=3)
    with pytest.raises(ConfigError, match="valid: cup, stone"):
        synth.plan("mad", objects=["cup", "fork"])
    with pytest.raises(ConfigError, match="valid: .*drink"):
        synth.plan("mad", actions={"cup": ["juggle"]})


def test_tiny_dataset_validates(tiny):
    ds = load_dataset(tiny)  # raises on any problem (checks forces and boxes files too)
    assert len(ds.records) == len(synth.plan("tiny")) == 30
    assert ds.info["forces"]["unit"] == "newton" and ds.info["forces"]["fingers"] == list(FINGERS)
    for rec in ds.records:
        assert 0 < rec.touch_frame < rec.n_frames - 1
        f = read_forces(rec, ds.info)
        assert f.shape == (rec.n_frames, 4)
        assert np.all(f[: rec.touch_frame + 1] == 0) and f[rec.touch_frame + 3:].max() > 0.2
        assert f.max() <= 8.9
        b = read_boxes(rec)
        assert np.all(b[:, 2] > b[:, 0] + 3) and np.all(b[:, 3] > b[:, 1] + 3)  # the hand is always in view
        assert np.all(b[:, :2] >= 0) and np.all(b[:, 2] <= 95) and np.all(b[:, 3] <= 71)


def test_video_frame_count_matches(tiny):
    ds = load_dataset(tiny, check_files=False)
    for rec in ds.records[::7]:
        cap = cv2.VideoCapture(str(rec.video))
        n = 0
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            assert fr.shape == (72, 96, 3)
            n += 1
        cap.release()
        assert n == rec.n_frames


@pytest.mark.slow
def test_deterministic_subset_invariant_and_seed_dependent(tiny, tmp_path):
    again = synth.generate("tiny", tmp_path / "again", seed=0, progress=False, workers=1)
    for rel in _files(tiny):  # byte-identical manifest, dataset.json, forces and boxes
        assert filecmp.cmp(tiny / rel, again / rel, shallow=False), rel
    one = synth.generate("tiny", tmp_path / "one", seed=0, progress=False, subjects=["s02"], reps=1)
    sid = "s02_cup_pour_01"  # a clip does not depend on which others are generated with it
    assert filecmp.cmp(one / f"forces/{sid}.csv", tiny / f"forces/{sid}.csv", shallow=False)
    assert filecmp.cmp(one / f"boxes/{sid}.csv", tiny / f"boxes/{sid}.csv", shallow=False)
    other = synth.generate("tiny", tmp_path / "other", seed=1, progress=False, subjects=["s02"], reps=1)
    assert (other / "manifest.csv").read_bytes() != (one / "manifest.csv").read_bytes()
    assert (other / f"boxes/{sid}.csv").read_bytes() != (one / f"boxes/{sid}.csv").read_bytes()
    with pytest.raises(ConfigError, match="other settings"):
        synth.generate("tiny", tmp_path / "one", seed=5, progress=False, subjects=["s02"], reps=1)


def test_resume_renders_only_missing_clip(tiny, tmp_path):
    root = tmp_path / "resume"
    shutil.copytree(tiny, root)
    manifest = (root / "manifest.csv").read_bytes()
    sid = "s03_cup_shake_02"
    for sub, ext in (("videos", "mp4"), ("forces", "csv"), ("boxes", "csv")):
        (root / sub / f"{sid}.{ext}").unlink()
    (root / "manifest.csv").unlink()
    (root / "dataset.json").unlink()
    done = synth.run("tiny", root, seed=0, progress=False)
    assert done.root == root and done.rendered == [sid] and done.skipped == 29
    assert done.frames == next(s.n_frames for s in synth.plan("tiny") if s.seq_id == sid)
    assert (root / "manifest.csv").read_bytes() == manifest
    assert filecmp.cmp(root / f"forces/{sid}.csv", tiny / f"forces/{sid}.csv", shallow=False)
    load_dataset(root)


def test_haf_volts_recover_true_forces(haf):
    """read_forces (50 Hz notch + volts->newtons + resampling onto frame times) recovers the noise-free
    per-frame forces. Tolerance: the 4 mV sensor noise times the glove's slope (at most ~7.5 N/V near
    full scale) is ~0.03 N s.d. per sample, so 0.15 N (1.7 % of the 8.9 N range) on the worst sample
    and 0.02 N on average; without the notch the 60 mV mains hum leaves errors several times larger."""
    ds = load_dataset(haf)
    finfo = ds.info["forces"]
    assert finfo["unit"] == "volt" and finfo["rate_hz"] == 240.0 and finfo["glove"]["mains_hz"] == 50.0
    worst, raw_worst = 0.0, 0.0
    for rec in ds.records:
        header = (rec.forces.read_text().splitlines()[0]).split(",")
        assert header == ["time", *FINGERS]
        true = np.loadtxt(haf / f"forces_true/{rec.seq_id}.csv", delimiter=",", skiprows=1)
        got = read_forces(rec, ds.info)
        assert got.shape == true.shape == (rec.n_frames, 4)
        err = np.abs(got - true)
        assert err.mean() < 0.02
        worst = max(worst, err.max())
        log = np.loadtxt(rec.forces, delimiter=",", skiprows=1)
        g = finfo["glove"]
        raw = glove.resample_to_frames(log[:, 0], glove.volts_to_newtons(log[:, 1:], g["v_in"], g["c1"], g["c2"]),
                                       rec.n_frames, rec.fps, rec.force_offset)
        raw_worst = max(raw_worst, np.abs(raw - true).max())
        assert true[: rec.touch_frame + 1].max() == 0 and true.max() > 0.5
    assert worst < 0.15 and raw_worst > 3 * worst


def test_forces_follow_the_action():
    cfg = synth.resolve("mad", width=96, height=72)
    specs = {(s.object, s.action): s for s in plan_clips(cfg, 0) if s.subject == "s01" and s.rep == 0}

    def forces(obj, action):
        c = Clip(specs[(obj, action)], cfg, 0)
        t = np.arange(-0.2, c.T, 1 / 240)
        return c.forces_at(t)

    sq = forces("sponge", "squeeze").mean(1)
    peaks, _ = find_peaks(sq, prominence=0.3 * sq.max())
    assert len(peaks) == 3  # three squeezes
    cut = forces("knife", "cut")
    assert cut[:, FINGERS.index("pointer")].mean() > cut[:, [0, 1, 3]].mean(0).max()  # pointer highest
    grind, move = forces("stone", "grind"), forces("stone", "move")
    assert grind[:, :2].mean() > 2 * move[:, :2].mean()  # grinding presses ring and middle too
    pound = forces("cup", "pound").mean(1)
    assert len(find_peaks(pound, prominence=0.3 * pound.max())[0]) >= 2  # impacts


def test_preview_contact_sheet(tiny, tmp_path):
    png = synth.preview(tiny, tmp_path / "sheet.png", per_row=4)
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 5 * 40 and img.shape[1] >= 4 * 160


@pytest.mark.slow
def test_calibration_simple_model_is_above_chance_but_not_perfect(tmp_path_factory):
    """A simple model (logistic regression on HOG of the true hand box, leave-one-subject-out) on a small
    SynthMAD set: clearly above chance late in the clip, near chance early in the approach, never perfect."""
    from sklearn.linear_model import LogisticRegression

    from manipred.features.cache import CropConfig, extract
    from manipred.data.manifest import load_dataset

    root = synth.generate("tiny", tmp_path_factory.mktemp("calib") / "d", progress=False, subjects=4, reps=3)
    ds = load_dataset(root)
    ex = extract(ds, "boxes", "hog", CropConfig(scale=1.6), tmp_path_factory.mktemp("calib_cache"))

    def at(frac_of_clip):
        return np.stack([np.load(ex.paths[r.seq_id])[int(frac_of_clip * (r.n_frames - 1))] for r in ds.records])

    y = np.array([r.action for r in ds.records])
    subj = np.array([r.subject for r in ds.records])
    accs = {}
    for frac in (0.05, 1.0):
        x, hits = at(frac), []
        for s in sorted(set(subj)):
            clf = LogisticRegression(max_iter=2000).fit(x[subj != s], y[subj != s])
            hits += list(clf.predict(x[subj == s]) == y[subj == s])
        accs[frac] = float(np.mean(hits))
    chance = 1 / 5
    print("calibration accuracy (5% into the clip, last frame):", accs)
    assert accs[1.0] > chance + 0.2, accs
    assert accs[1.0] < 1.0, accs
    assert accs[0.05] < accs[1.0] - 0.15, accs
