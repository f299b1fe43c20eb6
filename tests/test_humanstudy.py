"""Human study: design balance, cut frames, seeds, the scorer (known accuracies / Wilson CIs), the model side by side,
serving, and the page driven in headless Chromium (without Chromium: skipped, saying how to install it; failed under CI=true)."""
from __future__ import annotations

import html
import json
import re
import urllib.request
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipred.core.contract import SequencePrediction, save_predictions
from manipred.data.manifest import load_dataset, write_dataset
from manipred.core.errors import ConfigError, DataError
from manipred.apps.humanstudy import cli
from manipred.apps.humanstudy.make import decode_frame, make_study, plan_study, read_clip
from manipred.apps.humanstudy.score import markdown, score_study, wilson
from manipred.apps.humanstudy.serve import make_server
from tests.browser import dump_dom, require_chromium

ACTIONS = {"cup": ["drink", "pound", "shake", "move", "pour"],
           "sponge": ["squeeze", "flip", "wash", "wipe", "scratch"]}
OFFSETS = (-10, 0, 10, 20)
SEQS_PER_ACTION = 4  # 1 training demo + 3 test sequences


def frame_value(t: int) -> int:
    """Every pixel of frame t has this grey level, so a decoded patch tells which frame it came from."""
    return 5 + 6 * t


def make_frames_dataset(root: Path) -> Path:
    """Frame-folder videos of uniform grey frames (value ``frame_value(t)``), boxes, touch frames 14..17."""
    rows = []
    for o, acts in ACTIONS.items():
        for a in acts:
            for r in range(SEQS_PER_ACTION):
                sid = f"s{r}_{o}_{a}"
                n, touch = 38 + r % 3, 14 + r
                fdir = root / "frames" / sid
                fdir.mkdir(parents=True)
                for t in range(n):
                    cv2.imwrite(str(fdir / f"{t:03d}.png"), np.full((24, 32, 3), frame_value(t), np.uint8))
                (root / "boxes").mkdir(exist_ok=True)
                (root / "boxes" / f"{sid}.csv").write_text("x0,y0,x1,y1\n" + "8,4,24,20\n" * n)
                rows.append({"seq_id": sid, "subject": f"s{r}", "object": o, "action": a, "n_frames": n,
                             "touch_frame": touch, "video": f"frames/{sid}", "fps": 30.0,
                             "boxes": f"boxes/{sid}.csv"})
    write_dataset(root, {"name": "frames-test", "actions": ACTIONS}, rows)
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return make_frames_dataset(tmp_path_factory.mktemp("hs_data"))


@pytest.fixture(scope="module")
def ds(data):
    return load_dataset(data)


@pytest.fixture(scope="module")
def study2(data, tmp_path_factory) -> Path:
    """Two participants, both objects, 40 segments per object (2 per action x offset), no feedback."""
    out = tmp_path_factory.mktemp("hs_study") / "study"
    make_study(data, out, participants=2, segments_per_participant=40, offsets=OFFSETS, seed=3, tracker="boxes",
               size=16, fps=60, progress=False)
    return out


# ------------------------------------------------------------------------------------------------ design
def test_balance_per_participant(ds):
    d = plan_study(ds, participants=3, segments_per_participant=40, offsets=OFFSETS, seed=1)
    assert d["objects"] == ["cup", "sponge"]  # the paper's trio is not all there: every object
    demos = {x["seq_id"] for o in d["objects"] for x in d["training"][o]}
    assert len(demos) == 10 and all(len(d["training"][o]) == 5 for o in d["objects"])
    for p in d["participants"]:
        trials = p["trials"]
        assert [t["trial"] for t in trials] == list(range(1, 81))
        assert sorted(p["objects"]) == ["cup", "sponge"]
        assert [t["object"] for t in trials] == [p["objects"][0]] * 40 + [p["objects"][1]] * 40  # object blocks
        for o in d["objects"]:
            cells = Counter((t["action"], t["offset"]) for t in trials if t["object"] == o)
            assert cells == {(a, f): 2 for a in ACTIONS[o] for f in OFFSETS}
            for a in ACTIONS[o]:  # distinct sequences within a cell
                for f in OFFSETS:
                    seqs = [t["seq_id"] for t in trials if t["object"] == o and t["action"] == a and t["offset"] == f]
                    assert len(set(seqs)) == 2
        assert not demos & {t["seq_id"] for t in trials}  # training demos are never test segments
        for t in trials:
            seg = d["segments"][t["segment"]]
            assert t["cut_frame"] == seg["cut_frame"] == seg["touch_frame"] + t["offset"]
            assert seg["seq_id"] == t["seq_id"] and seg["action"] == t["action"]


def test_feedback_sets_balanced_and_least_used(ds):
    d = plan_study(ds, participants=2, segments_per_participant=20, offsets=OFFSETS, feedback=True, sets=3, seed=0)
    assert d["repeats"] == 0  # 3 test sequences per cell, 3 sets of 1 each: every set gets a new one
    for p in d["participants"]:
        for o in ACTIONS:
            for s in (1, 2, 3):
                cells = Counter((t["action"], t["offset"]) for t in p["trials"] if t["object"] == o and t["set"] == s)
                assert cells == {(a, f): 1 for a in ACTIONS[o] for f in OFFSETS}
            for a in ACTIONS[o]:
                seqs = [t["seq_id"] for t in p["trials"] if t["object"] == o and t["action"] == a and t["offset"] == 0]
                assert len(seqs) == len(set(seqs)) == 3
        sets_in_order = [t["set"] for t in p["trials"] if t["object"] == p["objects"][0]]
        assert sets_in_order == sorted(sets_in_order)
    d4 = plan_study(ds, participants=1, segments_per_participant=20, offsets=OFFSETS, feedback=True, sets=4)
    assert d4["repeats"] == 2 * 5 * 4  # 4 sets from 3 sequences: one repeat per cell and object


def test_design_errors(ds):
    with pytest.raises(ConfigError, match="multiple of 5 actions x 4 offsets = 20"):
        plan_study(ds, segments_per_participant=30, offsets=OFFSETS)
    with pytest.raises(DataError, match=r"offset \+30: 0 test sequence"):
        plan_study(ds, segments_per_participant=20, offsets=(0, 30))
    with pytest.raises(DataError, match="need 4 distinct"):  # only 3 test sequences per cell
        plan_study(ds, segments_per_participant=80, offsets=OFFSETS)
    with pytest.raises(DataError, match="not in the dataset"):
        plan_study(ds, objects=["spoon"])
    with pytest.raises(ConfigError, match="needs --feedback"):
        plan_study(ds, sets=2, segments_per_participant=20)


def test_seeds(ds, data, study2, tmp_path):
    a = plan_study(ds, participants=2, offsets=OFFSETS, seed=7)
    assert a == plan_study(ds, participants=2, offsets=OFFSETS, seed=7)
    b = plan_study(ds, participants=2, offsets=OFFSETS, seed=8)
    first = lambda d: [t["segment"] for t in d["participants"][0]["trials"]]  # noqa: E731
    assert first(a) != first(b)
    assert a["participants"][0]["trials"] != a["participants"][1]["trials"]  # randomised per participant
    again = tmp_path / "again"
    make_study(data, again, participants=2, segments_per_participant=40, offsets=OFFSETS, seed=3, tracker="boxes",
               size=16, fps=60, progress=False)
    assert (again / "study.json").read_bytes() == (study2 / "study.json").read_bytes()
    files = sorted(p.relative_to(study2) for p in study2.rglob("*.js"))
    assert files == sorted(p.relative_to(again) for p in again.rglob("*.js"))
    assert all((study2 / f).read_bytes() == (again / f).read_bytes() for f in files)


# ------------------------------------------------------------------------------------------------ clips
def test_no_segment_frame_past_its_cut(study2):
    study = json.loads((study2 / "study.json").read_text())
    assert study["settings"]["tracker"] == "boxes" and len(study["segments"]) > 40
    for seg in study["segments"].values():
        clip = read_clip(study2 / seg["file"])
        cut = seg["cut_frame"]
        assert (clip["first_frame"], clip["last_frame"]) == (0, cut)
        assert len(clip["frames"]) == cut + 1 == seg["n_frames"]
        values = [float(decode_frame(u).mean()) for u in clip["frames"]]
        assert np.allclose(values, [frame_value(t) for t in range(cut + 1)], atol=2.5), seg["id"]
        assert max(values) < frame_value(cut) + 3  # nothing from frame cut+1 (6 grey levels brighter) or later
    for demos in study["training"].values():  # training: the full sequence
        for d in demos:
            clip = read_clip(study2 / d["file"])
            assert len(clip["frames"]) == d["n_frames"]
    page = {p.name for p in study2.iterdir()}
    assert {"index.html", "app.js", "study.css", "study.js", "study.json", "segments", "training"} <= page
    assert json.loads((study2 / "study.js").read_text().removeprefix("window.HS_STUDY = ").rstrip().rstrip(";")) \
        == study


def test_max_frames_and_remake(data, tmp_path):
    out = tmp_path / "s"
    make_study(data, out, objects=["cup"], segments_per_participant=20, offsets=(0, 10), seed=0, tracker="boxes",
               size=16, max_frames=5, progress=False)
    study = json.loads((out / "study.json").read_text())
    for seg in study["segments"].values():
        clip = read_clip(out / seg["file"])
        assert seg["start_frame"] == seg["cut_frame"] - 4 and len(clip["frames"]) == 5
        assert abs(decode_frame(clip["frames"][0]).mean() - frame_value(seg["start_frame"])) < 2.5
    make_study(data, out, objects=["cup"], segments_per_participant=10, offsets=(0, 10), seed=1, tracker="boxes",
               size=16, progress=False)
    study = json.loads((out / "study.json").read_text())
    assert {p.stem for p in (out / "segments").glob("*.js")} == set(study["segments"])  # stale clips removed
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(DataError, match="not a study folder"):
        make_study(data, tmp_path / "other", objects=["cup"], segments_per_participant=10, offsets=(0, 10))


@pytest.mark.slow  # renders a video set and runs the real ``make`` command
def test_patches_are_the_models_patches(tmp_path):
    """On a synthetic video dataset with the default camshift tracker, the segment frames are the feature
    cache's hand patches (same tracker steps and crop), JPEG-compressed."""
    from manipred.data import synth
    from manipred.features.cache import CropConfig, _PatchSequences

    root = synth.generate("tiny", tmp_path / "tiny", progress=False, workers=1)
    out = tmp_path / "study"
    cli.main(["make", "--data", str(root), "--out", str(out), "--offsets", "-5", "0", "5", "10",
              "--segments-per-participant", "20", "--size", "64"])
    study = json.loads((out / "study.json").read_text())
    recs = {r.seq_id: r for r in load_dataset(root).records}
    seg = max(study["segments"].values(), key=lambda s: s["cut_frame"])
    patches = _PatchSequences([recs[seg["seq_id"]]], "camshift", CropConfig(), 64)[0][1]
    frames = [decode_frame(u) for u in read_clip(out / seg["file"])["frames"]]
    assert len(frames) == seg["cut_frame"] + 1
    diff = np.abs(np.stack(frames).astype(float) - patches[:len(frames)].astype(float)).mean(axis=(1, 2, 3))
    assert diff.max() < 6.0, diff  # JPEG noise only
    other = np.abs(np.stack(frames).astype(float) - patches[-len(frames):].astype(float)).mean()
    assert other > diff.mean()  # a wrong alignment would be further off


# ------------------------------------------------------------------------------------------------ scoring
def _responses(study: dict, pid: str, answer, path: Path, study_id: str | None = None) -> Path:
    p = next(x for x in study["participants"] if x["id"] == pid)
    rows = []
    for t in p["trials"]:
        a = answer(t)
        rows.append({"trial": t["trial"], "set": t["set"], "segment": t["segment"], "offset": t["offset"],
                     "answer": a, "correct_answer": t["action"], "correct": a == t["action"], "rt_ms": 800.0})
    doc = {"schema": 1, "kind": "manipred-humanstudy-responses", "study_id": study_id or study["study_id"],
           "participant": pid.lower(), "design": pid, "complete": True, "responses": rows}
    path.write_text(json.dumps(doc))
    return path


def _wrong(study, t):
    acts = study["actions"][t["object"]]
    return acts[(acts.index(t["action"]) + 1) % len(acts)]


def test_wilson_known_values():
    assert wilson(0, 0) == (None, None, None)
    p, lo, hi = wilson(0, 10)
    assert p == 0 and lo == 0 and hi == pytest.approx(0.2775, abs=1e-4)
    p, lo, hi = wilson(10, 20)
    assert (lo, hi) == (pytest.approx(0.2993, abs=1e-4), pytest.approx(0.7007, abs=1e-4))
    p, lo, hi = wilson(8, 10)
    assert (lo, hi) == (pytest.approx(0.4902, abs=1e-4), pytest.approx(0.9433, abs=1e-4))


def test_score_hand_made_responses(study2, tmp_path):
    study = json.loads((study2 / "study.json").read_text())
    # P01 is right from the touching point on, wrong before; P02 is always right
    r1 = _responses(study, "P01", lambda t: t["action"] if t["offset"] >= 0 else _wrong(study, t), tmp_path / "1.json")
    r2 = _responses(study, "P02", lambda t: t["action"], tmp_path / "2.json")
    res = score_study(study2, [r1, r2])
    assert res["n_trials"] == 160 and res["participants"] == ["P01", "P02"]
    for o in ACTIONS:
        c = res["by_object"][o]["-10"]  # 10 trials each, P01 all wrong, P02 all right
        assert (c["correct"], c["n"], c["acc"]) == (10, 20, 0.5)
        assert (c["ci_low"], c["ci_high"]) == (pytest.approx(0.2993, abs=1e-4), pytest.approx(0.7007, abs=1e-4))
        assert res["by_object"][o]["10"]["acc"] == 1.0 and res["by_object"][o]["all"]["acc"] == pytest.approx(70 / 80)
        for a in ACTIONS[o]:
            assert res["by_action"][o][a]["-10"] == {"correct": 2, "n": 4, "acc": 0.5, **dict(
                zip(("ci_low", "ci_high"), wilson(2, 4)[1:]))}
    assert res["overall"]["acc"] == pytest.approx(140 / 160) and "by_set" not in res
    text = markdown(res)
    assert "| cup | 50% [30–70] (n=20) | 100% [" in text and "## Humans per action" in text
    with pytest.raises(DataError, match="second responses file for participant P01"):
        score_study(study2, [r1, r1])
    with pytest.raises(DataError, match="responses to study 'bogus'"):
        score_study(study2, [_responses(study, "P01", lambda t: t["action"], tmp_path / "x.json", "bogus")])
    bad = json.loads(r2.read_text())
    bad["responses"][0]["correct_answer"] = _wrong(study, study["participants"][1]["trials"][0])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(DataError, match="but the design says"):
        score_study(study2, [tmp_path / "bad.json"])


def test_score_learning_across_sets(data, tmp_path):
    out = tmp_path / "fb"
    make_study(data, out, objects=["cup"], participants=1, segments_per_participant=20, offsets=OFFSETS,
               feedback=True, sets=3, tracker="boxes", size=8, progress=False)
    study = json.loads((out / "study.json").read_text())
    r = _responses(study, "P01", lambda t: t["action"] if t["set"] >= 2 else _wrong(study, t), tmp_path / "r.json")
    res = score_study(out, [r])
    assert [res["by_set"]["cup"][s]["all"]["acc"] for s in ("1", "2", "3")] == [0.0, 1.0, 1.0]
    learn = res["learning"]["cup"]["all"]
    assert learn["diff"] == 1.0 and 0 < learn["ci_low"] < 1 and learn["ci_high"] == pytest.approx(1.0)
    assert "## Learning across sets (feedback)" in markdown(res)


def test_model_side_by_side(study2, tmp_path):
    study = json.loads((study2 / "study.json").read_text())
    ds = load_dataset(study["dataset"]["root"])
    names = [f"{o}/{a}" for o, acts in ACTIONS.items() for a in acts]
    preds = []
    for r in ds.records:
        if r.object != "cup":
            continue  # the run has no sponge sequences: left out of C, reported as coverage
        T, c = r.n_frames, names.index(r.label)
        probs = np.full((T, len(names)), 0.01)
        wrong = names.index(f"cup/{_wrong(study, {'object': 'cup', 'action': r.action})}")
        probs[: r.touch_frame, wrong] = 0.3
        probs[: r.touch_frame, names.index("sponge/wash")] = 0.6  # another object's class: must be ignored
        probs[r.touch_frame:, c] = 0.9
        preds.append(SequencePrediction(r.seq_id, probs / probs.sum(1, keepdims=True), c, names,
                                        touch_frame=r.touch_frame))
    run = tmp_path / "run"
    save_predictions(preds, run / "predictions.npz")
    resp = _responses(study, "P01", lambda t: t["action"] if t["offset"] >= 10 else _wrong(study, t),
                      tmp_path / "r.json")
    res = score_study(study2, [resp], model=run)
    m = res["model"]
    shown_cup = {t["segment"] for t in study["participants"][0]["trials"] if t["object"] == "cup"}
    assert m["coverage"]["covered"] == len(shown_cup) and m["coverage"]["segments"] == 80
    assert len(m["coverage"]["missing_sequences"]) == 15  # sponge test sequences P01 saw
    cup = m["by_object"]["cup"]
    assert cup["-10"]["acc"] == 0.0 and cup["0"]["acc"] == cup["10"]["acc"] == cup["20"]["acc"] == 1.0
    assert cup["0"]["n"] == len({s for s in shown_cup if study["segments"][s]["offset"] == 0}) == 10
    assert m["by_object"]["sponge"]["all"]["n"] == 0
    assert m["humans_on_covered"]["cup"] == res["by_object"]["cup"]
    assert m["humans_on_covered"]["sponge"]["all"]["n"] == 0
    text = markdown(res)
    assert "| cup | C | 0% [0–28] (n=10) | 100% [72–100] (n=10) |" in text and "| sponge | C | — |" in text
    assert "H∩C" in text and "covers 40 of 80 segments" in text
    # the CLI: Markdown + JSON + the C-vs-H PNG
    out = tmp_path / "rep" / "score.md"
    assert cli.main(["score", str(study2), str(resp), "--model", str(run), "--out", str(out)]) == 0
    assert out.read_text() == text
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(out.with_suffix(".json").read_text())["model"]["by_object"]["cup"]["10"]["acc"] == 1.0
    short = [SequencePrediction(p.seq_id, p.probs[:-1], p.target, names) for p in preds]
    save_predictions(short, tmp_path / "short.npz")
    with pytest.raises(DataError, match="predicted frames but the study's dataset has"):
        score_study(study2, [resp], model=tmp_path / "short.npz")


def test_serve_localhost_only(study2):
    srv = make_server(study2, port=0, quiet=True)
    import threading

    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        assert srv.server_address[0] == "127.0.0.1"
        base = f"http://127.0.0.1:{srv.server_port}"
        with urllib.request.urlopen(f"{base}/index.html", timeout=5) as r:
            assert r.status == 200 and b"app.js" in r.read()
        with urllib.request.urlopen(f"{base}/study.js", timeout=5) as r:
            assert r.headers["Content-Type"].startswith("text/javascript")
    finally:
        srv.shutdown()
        srv.server_close()
    with pytest.raises(DataError, match="not a study folder"):
        make_server(study2 / "segments", port=0)


# ------------------------------------------------------------------------------------------------ the page
def _run_page(url: str, tmp_path: Path, budget_ms: int = 600000) -> tuple[dict | None, str]:
    dom, stderr = dump_dom(url, tmp_path / "chromium-profile", f"--virtual-time-budget={budget_ms}")
    err = re.search(r'<pre id="hs-error"[^>]*>(.*?)</pre>', dom, re.S)
    got = re.search(r'<pre id="hs-responses"([^>]*)>(.*?)</pre>', dom, re.S)
    assert got is not None, f"no page DOM from Chromium: {stderr[-2000:]}"
    assert 'data-downloads="1"' in got.group(1) or not got.group(2).strip()  # the download button made its Blob
    text = html.unescape(got.group(2)).strip()
    return (json.loads(text) if text else None), html.unescape(err.group(1)).strip() if err else ""


@pytest.mark.slow
def test_page_feedback_study_in_chromium(data, tmp_path):
    require_chromium()
    out = tmp_path / "fb"
    make_study(data, out, participants=2, segments_per_participant=10, offsets=(0, 10), feedback=True, sets=2,
               seed=5, tracker="boxes", size=16, fps=60, progress=False)
    study = json.loads((out / "study.json").read_text())
    doc, err = _run_page((out / "index.html").as_uri() + "?autotest=1&pid=P02&answer=cycle", tmp_path)
    assert err == "" and doc is not None, err
    design = study["participants"][1]["trials"]
    assert doc["study_id"] == study["study_id"] and doc["design"] == "P02" and doc["complete"] is True
    assert doc["feedback"] is True and len(doc["responses"]) == len(design) == 40  # 2 objects x 2 sets x 10
    for i, (r, t) in enumerate(zip(doc["responses"], design)):
        acts = study["actions"][t["object"]]
        assert {"trial", "segment", "offset", "answer", "correct_answer", "rt_ms", "set"} <= set(r)
        assert (r["trial"], r["segment"], r["offset"], r["set"]) == (t["trial"], t["segment"], t["offset"], t["set"])
        assert r["correct_answer"] == t["action"] and r["answer"] == acts[i % len(acts)]
        assert r["correct"] == (r["answer"] == r["correct_answer"])
        assert isinstance(r["rt_ms"], (int, float)) and 0 <= r["rt_ms"] < 60000
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(doc))
    res = score_study(out, [path])
    assert res["n_trials"] == 40 and res["overall"]["correct"] == sum(r["correct"] for r in doc["responses"])
    assert set(res["by_set"]["cup"]) == {"1", "2"}


@pytest.mark.slow
def test_page_served_over_http_in_chromium(study2, tmp_path):
    require_chromium()
    srv = make_server(study2, port=0, quiet=True)
    import threading

    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        doc, err = _run_page(f"http://127.0.0.1:{srv.server_port}/index.html?autotest=1&max_trials=3&answer=correct",
                             tmp_path)
    finally:
        srv.shutdown()
        srv.server_close()
    assert err == "" and doc is not None, err
    assert doc["design"] == "P01" and [r["trial"] for r in doc["responses"]] == [1, 2, 3]
    assert all(r["correct"] for r in doc["responses"]) and doc["feedback"] is False
