"""The annotation page (``manipred annotate``): the save endpoint's validation and atomic writes, box files,
resume state, the frames it serves, the shared server's write guards, the command, and the page itself driven
in headless Chromium as a user would (keys, clicks, a dragged box, a refused save, a reload)."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from manipred.apps.annotate.server import make_server
from manipred.apps.annotate.boxfile import BoxFile
from manipred.apps.cli import main
from manipred.data.boxes import read_boxes_file
from manipred.apps.webpage.serve import background
from tests.browser import Browser, BrowserError, require_chromium
from tests.conftest import BOX_MP4, REPO

ACTIONS = {"box": ["push", "lift", "open"], "cup": ["drink", "pour"]}
HEADER = "seq_id,subject,object,action,n_frames,touch_frame,video,fps,force_offset,boxes"


def frame_value(t: int) -> int:
    return 10 + 7 * t


def make_root(root: Path) -> Path:
    """a: the real clip (455 frames, nothing labelled); b, c, d: 64x48 frame folders of grey level
    ``frame_value(t)``; c is labelled and has a full box file without a ``visible`` column."""
    (root / "videos").mkdir(parents=True)
    os.symlink(BOX_MP4, root / "videos" / "a.mp4")
    for sid, n in (("b", 12), ("c", 10), ("d", 9)):
        for t in range(n):
            (root / "frames" / sid).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / "frames" / sid / f"{t:03d}.png"), np.full((48, 64, 3), frame_value(t), np.uint8))
    (root / "boxes").mkdir()
    rows_c = "".join(f"{t},2,{30 + t},40,0.9\n" for t in range(10))
    (root / "boxes" / "c.csv").write_text("x0,y0,x1,y1,score\n" + rows_c)
    (root / "dataset.json").write_text(json.dumps({"schema": 1, "name": "mine", "actions": ACTIONS}))
    (root / "manifest.csv").write_text(
        HEADER + "\n"
        "a,s1,box,,455,,videos/a.mp4,30.000,,\n"
        "b,s1,cup,pour,12,,frames/b,15,0.50,\n"
        'c,"s 2, left",cup,drink,10,3,frames/c,15,,boxes/c.csv\n'
        "d,s2,box,,9,4,frames/d,15,,\n")
    return root


@pytest.fixture
def root(tmp_path) -> Path:
    return make_root(tmp_path / "ds")


@pytest.fixture
def server(root):
    srv = background(make_server(root, port=0, quiet=True))
    srv.base = f"http://127.0.0.1:{srv.server_port}/"
    yield srv
    srv.shutdown()
    srv.server_close()
    srv.api.close()


def request(srv, path: str, body=None, headers: dict | None = None) -> tuple[int, object]:
    data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    hdrs = {"Content-Type": "application/json", **(headers or {})} if data is not None else dict(headers or {})
    req = urllib.request.Request(srv.base + path, data, hdrs)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            raw, status, ctype = r.read(), r.status, r.headers["Content-Type"]
    except urllib.error.HTTPError as e:
        raw, status, ctype = e.read(), e.code, e.headers["Content-Type"]
    return status, (json.loads(raw) if ctype == "application/json" else raw)


def rows(root: Path) -> list[dict]:
    with open(root / "manifest.csv", newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------------------------ saving
BAD = [
    ("unknown seq", {"seq_id": "zz", "touch_frame": 1, "action": "push"}, "seq_id 'zz': not in manifest.csv"),
    ("no seq", {"touch_frame": 1, "action": "push"}, "seq_id None: not in manifest.csv"),
    ("touch past the end", {"seq_id": "b", "touch_frame": 12, "action": "pour"}, "touch_frame 12: outside the clip b"),
    ("negative touch", {"seq_id": "b", "touch_frame": -1, "action": "pour"}, "touch_frame -1: outside"),
    ("touch not an int", {"seq_id": "b", "touch_frame": 2.5, "action": "pour"}, "touch_frame 2.5: not an integer"),
    ("touch a bool", {"seq_id": "b", "touch_frame": True, "action": "pour"}, "touch_frame True: not an integer"),
    ("another object's action", {"seq_id": "b", "touch_frame": 2, "action": "push"},
     "action 'push': not among cup's declared actions (drink, pour)"),
    ("action cleared", {"seq_id": "b", "touch_frame": 2, "action": ""}, "action '': not among cup's"),
    ("box of 3 numbers", {"seq_id": "b", "touch_frame": 2, "action": "pour", "boxes": {"1": [1, 2, 3]}},
     "boxes frame 1: [1, 2, 3] is not 4 finite numbers"),
    ("box with a string", {"seq_id": "b", "action": "pour", "boxes": {"1": [1, 2, "3", 4]}}, "not 4 finite numbers"),
    ("box outside the frame", {"seq_id": "b", "action": "pour", "boxes": {"1": [1, 2, 65, 40]}},
     "boxes frame 1: [1, 2, 65, 40] not inside the 64x48 frame"),
    ("box upside down", {"seq_id": "b", "action": "pour", "boxes": {"1": [30, 2, 10, 40]}}, "not inside the 64x48"),
    ("box frame past the end", {"seq_id": "b", "action": "pour", "boxes": {"12": [1, 2, 3, 4]}},
     "boxes frame '12': not a frame of b (0..11)"),
    ("box frame not a number", {"seq_id": "b", "action": "pour", "boxes": {"x": None}}, "boxes frame 'x'"),
    ("unknown field", {"seq_id": "b", "action": "pour", "touch": 3}, "payload: unknown field 'touch'"),
    ("not an object", [1, 2], "payload: not a JSON object"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_save_refuses_bad_payloads(server, root, case):
    """Each bad payload: 400 with one line naming the field, and manifest.csv byte for byte as it was.
    Broken on purpose: dropping the range check in ``Store._touch`` makes 'touch past the end' save (200)."""
    _, payload, expected = case
    before = (root / "manifest.csv").read_bytes()
    status, body = request(server, "api/save", payload)
    assert status == 400 and expected in body["error"], body
    assert "\n" not in body["error"]
    assert (root / "manifest.csv").read_bytes() == before
    assert not (root / "boxes" / "b.csv").exists()


def test_save_not_json(server, root):
    status, body = request(server, "api/save", b"{touch: 3")
    assert status == 400 and body["error"].startswith("payload: not JSON")


def test_save_changes_only_its_row(server, root):
    """Every other row, column and value (quoted fields, 30.000, 0.50, an empty boxes cell) stays as written."""
    text = (root / "manifest.csv").read_text().splitlines()
    status, body = request(server, "api/save", {"seq_id": "a", "touch_frame": 40, "action": "lift", "boxes": {}})
    assert status == 200 and body["touch_frame"] == 40 and body["action"] == "lift" and body["missing"] == []
    after = (root / "manifest.csv").read_text().splitlines()
    assert after[0] == HEADER and after[2:] == text[2:]
    assert after[1] == "a,s1,box,lift,455,40,videos/a.mp4,30.000,,"
    # empty = unknown: a touch frame can be cleared again; d's missing action may stay missing
    status, body = request(server, "api/save", {"seq_id": "a", "touch_frame": None, "action": "lift"})
    assert status == 200 and body["missing"] == ["touch_frame"] and rows(root)[0]["touch_frame"] == ""
    status, body = request(server, "api/save", {"seq_id": "d", "touch_frame": 5, "action": ""})
    assert status == 200 and body["missing"] == ["action"] and rows(root)[3]["touch_frame"] == "5"


def test_manifest_without_label_columns(tmp_path):
    """No touch_frame column (allowed: all unknown) and no action column yet: the page shows both missing and
    a save adds the columns, empty for the other rows; the dataset loader reads the result."""
    from manipred.apps.annotate.server import AnnotateApi
    from manipred.data.manifest import load_dataset

    root = make_root(tmp_path / "ds")
    (root / "manifest.csv").write_text("seq_id,subject,object,n_frames,video\nb,s1,cup,12,frames/b\n"
                                       "c,s2,cup,10,frames/c\n")
    api = AnnotateApi(root)
    try:
        assert [api.store.summary(c)["missing"] for c in api.store.clips().values()] == [["touch_frame", "action"]] * 2
        api.store.save({"seq_id": "c", "touch_frame": None, "action": "pour"}, api.frame_size)
        api.store.save({"seq_id": "b", "touch_frame": 4, "action": "drink"}, api.frame_size)
    finally:
        api.close()
    assert (root / "manifest.csv").read_text() == ("seq_id,subject,object,n_frames,video,action,touch_frame\n"
                                                   "b,s1,cup,12,frames/b,drink,4\nc,s2,cup,10,frames/c,pour,\n")
    recs = load_dataset(root).records
    assert [(r.action, r.touch_frame, r.has_touch) for r in recs] == [("drink", 4, True), ("pour", -1, False)]


def test_save_is_atomic(server, root, monkeypatch):
    """A manifest write that fails at the rename leaves manifest.csv as it was, puts the box file back (a new
    one removed, an edited one restored) and leaves no temp file.
    Broken on purpose: writing manifest.csv in place (``path.write_text``) fails the first assertion; not
    restoring the box file fails the second."""
    import manipred.core.io as mio

    before = (root / "manifest.csv").read_bytes()
    boxes_c = (root / "boxes" / "c.csv").read_bytes()
    assert request(server, "api/clip?seq=b")[1]["width"] == 64  # frames decoded before the disk "fills"
    real = os.replace

    def no_rename(src, dst):
        if str(dst).endswith("manifest.csv"):
            raise OSError(28, "No space left on device", str(dst))
        real(src, dst)

    monkeypatch.setattr(mio.os, "replace", no_rename)
    status, body = request(server, "api/save", {"seq_id": "b", "touch_frame": 3, "action": "drink"})
    assert status == 500 and "cannot write (No space left on device)" in body["error"], body
    assert (root / "manifest.csv").read_bytes() == before
    for sid in ("b", "c"):
        status, body = request(server, "api/save", {"seq_id": sid, "touch_frame": 3, "action": "drink",
                                                    "boxes": {"2": [1, 2, 30, 40]}})
        assert status == 500 and "nothing was changed" in body["error"]
    monkeypatch.undo()
    assert (root / "manifest.csv").read_bytes() == before
    assert not (root / "boxes" / "b.csv").exists() and (root / "boxes" / "c.csv").read_bytes() == boxes_c
    for clip in server.api.frames.clips.values():  # frame decoding (for the box checks) runs on: let it end
        if clip.thread is not None:
            clip.thread.join(timeout=60)
    assert not [p for p in root.rglob("*") if p.name.endswith(".tmp")]


def test_box_files(server, root):
    """A new box file: one row per frame, empty + visible 0 where there is no box, named in the manifest;
    an existing file keeps its rows and extra columns and gains ``visible``."""
    status, body = request(server, "api/save", {"seq_id": "b", "touch_frame": 3, "action": "pour",
                                                "boxes": {"2": [1.25, 2, 30.5, 40], "5": [0, 0, 64, 48]}})
    assert status == 200 and body["boxes"] == "boxes/b.csv" and rows(root)[1]["boxes"] == "boxes/b.csv"
    lines = (root / "boxes" / "b.csv").read_text().splitlines()
    assert lines[0] == "x0,y0,x1,y1,visible" and len(lines) == 13
    assert lines[3] == "1.25,2,30.5,40,1" and lines[6] == "0,0,64,48,1" and lines[1] == ",,,,0"
    status, _ = request(server, "api/save", {"seq_id": "b", "touch_frame": 3, "action": "pour", "boxes": {"5": None}})
    boxes = BoxFile.read(root / "boxes" / "b.csv", 12).boxes
    assert boxes[2] == [1.25, 2, 30.5, 40] and boxes[5] is None and sum(b is not None for b in boxes) == 1
    loaded = read_boxes_file(root / "boxes" / "b.csv", 12)  # what the dataset loader (tracker: boxes) reads
    assert loaded[2].tolist() == [1.25, 2, 30.5, 40] and np.isnan(np.delete(loaded, 2, axis=0)).all()
    status, clip = request(server, "api/clip?seq=b")
    assert clip["boxes"][2] == [1.25, 2, 30.5, 40] and (clip["width"], clip["height"]) == (64, 48)
    # c: x0,y0,x1,y1,score without visible
    status, _ = request(server, "api/save", {"seq_id": "c", "touch_frame": 3, "action": "drink",
                                             "boxes": {"4": None, "6": [5, 6, 7, 8]}})
    lines = (root / "boxes" / "c.csv").read_text().splitlines()
    assert lines[0] == "x0,y0,x1,y1,visible,score"
    assert lines[1] == "0,2,30,40,1,0.9" and lines[5] == ",,,,0,0.9" and lines[7] == "5,6,7,8,1,0.9"
    loaded = read_boxes_file(root / "boxes" / "c.csv", 10)
    assert np.isnan(loaded[4]).all() and loaded[6].tolist() == [5, 6, 7, 8] and loaded[9].tolist() == [9, 2, 39, 40]
    # a sparse file (frame column, other column order): read by frame, written back one row per frame
    (root / "boxes" / "c.csv").write_text("frame,Y0,x0,y1,x1\n7,1,2,3,4\n2,5,6,7,8\n")
    assert request(server, "api/clip?seq=c")[1]["boxes"][:3] == [None, None, [6, 5, 8, 7]]
    status, _ = request(server, "api/save", {"seq_id": "c", "action": "drink", "boxes": {"4": [1, 1, 9, 9]}})
    lines = (root / "boxes" / "c.csv").read_text().splitlines()
    assert lines[0] == "x0,y0,x1,y1,visible" and len(lines) == 11
    assert (lines[3], lines[5], lines[8], lines[1]) == ("6,5,8,7,1", "1,1,9,9,1", "2,1,4,3,1", ",,,,0")
    (root / "boxes" / "c.csv").write_text("cx,cy,w,h\n" + "1,1,1,1\n" * 10)
    status, clip = request(server, "api/clip?seq=c")
    assert clip["boxes"] is None and "the page edits pixel boxes" in clip["box_error"]
    status, body = request(server, "api/save", {"seq_id": "c", "action": "drink", "boxes": {"1": [1, 2, 3, 4]}})
    assert status == 400 and "header cx,cy,w,h" in body["error"]


def test_state_and_resume(server, root):
    """Resume: the last clip viewed while it still misses labels, else the first clip that does, each at its
    last frame viewed (ROOT/.annotate/state.json)."""
    _, d = request(server, "api/dataset")
    assert [c["seq_id"] for c in d["clips"]] == ["a", "b", "c", "d"]
    assert [c["missing"] for c in d["clips"]] == [["touch_frame", "action"], ["touch_frame"], [], ["action"]]
    assert d["resume"] == {"seq_id": "a", "frame": 0} and d["actions"] == ACTIONS
    assert request(server, "api/state", {"seq_id": "d", "frame": 7})[0] == 200
    assert request(server, "api/state", {"seq_id": "b", "frame": 2})[0] == 200
    assert json.loads((root / ".annotate" / "state.json").read_text())["frames"] == {"d": 7, "b": 2}
    assert request(server, "api/dataset")[1]["resume"] == {"seq_id": "b", "frame": 2}
    request(server, "api/save", {"seq_id": "b", "touch_frame": 3, "action": "pour"})
    assert request(server, "api/dataset")[1]["resume"] == {"seq_id": "a", "frame": 0}  # b is done: first missing
    request(server, "api/save", {"seq_id": "a", "touch_frame": 3, "action": "push"})
    assert request(server, "api/dataset")[1]["resume"] == {"seq_id": "d", "frame": 7}
    status, body = request(server, "api/state", {"seq_id": "d", "frame": 9})
    assert status == 400 and "frame 9: not a frame of d (0..8)" in body["error"]


def test_frames_are_the_decoded_frames(server, root):
    """Frame t served is frame t as the feature cache decodes it (frame folder: grey level; real clip: the
    same pixels as ``iter_frames`` up to JPEG noise, and further from its neighbours)."""
    from manipred.data.video import iter_frames

    for t in (0, 5, 11):
        status, jpg = request(server, f"api/frame?seq=b&t={t}")
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        assert status == 200 and img.shape == (48, 64, 3) and abs(img.mean() - frame_value(t)) < 1.5
    status, body = request(server, "api/frame?seq=b&t=12")
    assert status == 404 and "not a frame of b" in body["error"]
    real = [f for _, f in zip(range(31), iter_frames(BOX_MP4))]
    for t in (0, 30):
        status, jpg = request(server, f"api/frame?seq=a&t={t}")
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR).astype(float)
        own = np.abs(img - real[t]).mean()
        assert own < 3.0 and own < np.abs(img - real[t - 1 if t else 1]).mean(), (t, own)
    assert request(server, "api/clip?seq=zz")[0] == 404


def test_writes_only_from_this_page(server, root):
    """The shared server refuses a save without JSON content type, from another origin or host name; the
    human-study server (no API) refuses every POST."""
    ok = {"seq_id": "b", "touch_frame": 1, "action": "pour"}
    assert request(server, "api/save", ok, {"Content-Type": "text/plain"})[0] == 415
    status, body = request(server, "api/save", ok, {"Origin": "http://evil.example"})
    assert status == 403 and "not this page" in body["error"]
    assert request(server, "api/save", ok, {"Host": f"evil.example:{server.server_port}"})[0] == 403
    assert request(server, "api/save", ok, {"Origin": server.base.rstrip("/")})[0] == 200
    from manipred.apps.humanstudy.serve import make_server as study_server

    (root / "study").mkdir()
    (root / "study" / "index.html").write_text("<p>x</p>")
    (root / "study" / "study.json").write_text("{}")
    srv = background(study_server(root / "study", port=0, quiet=True))
    srv.base = f"http://127.0.0.1:{srv.server_port}/"
    try:
        assert request(srv, "index.html")[0] == 200
        assert request(srv, "api/save", ok)[0] == 405
    finally:
        srv.shutdown()
        srv.server_close()


# ------------------------------------------------------------------------------------------------ command
def test_command_errors(tmp_path, capsys):
    assert main(["annotate", str(tmp_path / "nowhere"), "--no-browser"]) == 2
    assert main(["annotate", str(tmp_path), "--no-browser"]) == 2
    (tmp_path / "manifest.csv").write_text(HEADER + "\n")
    assert main(["annotate", str(tmp_path), "--no-browser"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("manipred: error: ") for e in err), err
    assert "nowhere: dataset root is not a directory" in err[0]
    assert "manifest.csv: missing" in err[1] and "dataset.json: missing" in err[2]


@pytest.mark.slow
def test_command_serves_and_stops_on_ctrl_c(root):
    """Started with SIGINT ignored, as any command started with ``&`` from a script is (and as this test was
    whenever the suite itself ran that way): Ctrl-C must still stop the server. Broken on purpose: without
    ``webpage.serve.run`` setting the handler, the command never stops."""
    proc = subprocess.Popen([sys.executable, "-m", "manipred.apps.cli", "annotate", str(root), "--port", "0",
                             "--no-browser"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        line = proc.stdout.readline()
        assert "4 clips, 3 still missing labels" in line, line + proc.stderr.read()
        url = line.split(" at ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:") and url.endswith("/index.html")
        with urllib.request.urlopen(url, timeout=30) as r:
            assert b"annotate.js" in r.read()
        with urllib.request.urlopen(url.replace("index.html", "api/frame?seq=b&t=3"), timeout=30) as r:
            assert r.headers["Content-Type"] == "image/jpeg"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)  # a loaded CI machine is slow to start, not to stop
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and out.strip() == "stopped" and "Traceback" not in err, (out, err)


# ------------------------------------------------------------------------------------------------ the page
def shown(b: Browser, seq: str, frame: int) -> None:
    b.wait_for(f"document.body.dataset.shown === {json.dumps(f'{seq}#{frame}')}")


RIGHT, LEFT, SHIFT = dict(key="ArrowRight", keycode=39), dict(key="ArrowLeft", keycode=37), 8


def press(b: Browser, ch: str) -> None:
    b.key(ch, f"Key{ch.upper()}" if ch.isalpha() else f"Digit{ch}", ord(ch.upper()), text=ch)


def test_wait_for_retries_only_a_navigation_race():
    """An evaluation Chromium drops because a reload replaced the document is retried while navigating, and only
    then (CI once failed the page test on exactly this race). Broken on purpose: ignoring ``navigating`` fails it."""
    b = object.__new__(Browser)
    b.timeout = 5.0
    answers = iter([BrowserError("Runtime.evaluate: {'code': -32000, 'message': 'Inspected target navigated or "
                                 "closed'}"), False, True])

    def fake_eval(expression):
        a = next(answers)
        if isinstance(a, Exception):
            raise a
        return a
    b.eval = fake_eval
    assert b.wait_for("x", poll=0, navigating=True) is True
    answers = iter([BrowserError("Runtime.evaluate: {'code': -32000, 'message': 'Inspected target navigated or "
                                 "closed'}")])
    with pytest.raises(BrowserError, match="navigated"):
        b.wait_for("x", poll=0)
    answers = iter([BrowserError("x: ReferenceError: y is not defined")])
    with pytest.raises(BrowserError, match="ReferenceError"):
        b.wait_for("x", poll=0, navigating=True)


@pytest.mark.slow
def test_page_in_chromium(server, root, tmp_path):
    """Open, step frames, set touch and action, drag a box, save, see a refused save's reason, reload (resume),
    and read manifest.csv and the box file back. Without Chromium it skips, or fails under CI=true.
    Broken on purpose: saving the current frame as the touch frame (annotate.js ``touch_frame: cur.frame``)
    fails the manifest check; never posting the position (api/state) fails the resume."""
    require_chromium()
    text = (root / "manifest.csv").read_text()
    with Browser(tmp_path / "profile") as b:
        b.goto(server.base + "index.html")
        b.wait_for("document.body.dataset.ready")
        assert b.eval("document.body.dataset.ready") == "1", b.eval("document.getElementById('status').textContent")
        shown(b, "a", 0)  # resumes at the first clip missing labels
        assert b.eval("document.getElementById('todo-count').textContent") == "3 of 4 clips still missing labels"
        for _ in range(3):
            b.key(**RIGHT)
        shown(b, "a", 3)
        b.key(**RIGHT, modifiers=SHIFT)
        shown(b, "a", 13)
        b.key(**LEFT)
        shown(b, "a", 12)
        assert b.eval("document.getElementById('frame-label').textContent") == "frame 12 / 454"
        press(b, "t")
        assert b.eval("document.getElementById('touch-value').textContent") == "frame 12"
        b.click('#actions button[data-action="lift"]')
        b.key(**RIGHT)
        b.key(**RIGHT)
        shown(b, "a", 14)  # the box goes on frame 14, the touch stays at 12
        r = b.rect("#frame")
        b.drag((r[0] + 0.25 * r[2], r[1] + 0.25 * r[3]), (r[0] + 0.5 * r[2], r[1] + 0.6 * r[3]))
        box = b.eval("annotator.draft().boxes[14]")
        assert box == pytest.approx([160, 120, 320, 288], abs=2), box
        assert "(edited)" in b.eval("document.getElementById('box-value').textContent")
        b.click("#save")
        b.wait_for("document.body.dataset.saves === '1'")
        assert b.eval("document.getElementById('status').className") == "ok", b.eval(
            "document.getElementById('status').textContent")
        a = rows(root)[0]
        assert (a["touch_frame"], a["action"], a["boxes"]) == ("12", "lift", "boxes/a.csv")
        boxes = BoxFile.read(root / "boxes" / "a.csv", 455).boxes
        assert boxes[14] == pytest.approx(box) and sum(x is not None for x in boxes) == 1
        assert read_boxes_file(root / "boxes" / "a.csv", 455)[14] == pytest.approx(box, abs=0.01)
        assert (root / "manifest.csv").read_text().splitlines()[2:] == text.splitlines()[2:]

        # b: a save the server refuses shows its reason on the page; fixed, it saves
        b.click('#clip-list li[data-seq="b"]')
        shown(b, "b", 0)
        for _ in range(5):
            b.key(**RIGHT)
        shown(b, "b", 5)
        press(b, "t")
        b.key(key="Home", keycode=36)
        shown(b, "b", 0)
        press(b, "g")  # go to the touching frame
        shown(b, "b", 5)
        b.key(**LEFT)
        press(b, "1")  # cup's first action: drink
        assert b.eval("annotator.draft().action") == "drink"
        saved = (root / "manifest.csv").read_text()
        (root / "manifest.csv").write_text(saved.replace("b,s1,cup,pour,12,", "b,s1,cup,pour,4,"))
        press(b, "s")
        b.wait_for("document.body.dataset.saves === '2'")
        status = b.eval("document.getElementById('status').textContent")
        assert status == "not saved: touch_frame 5: outside the clip b (frames 0..3)", status
        assert b.eval("document.getElementById('status').className") == "error"
        assert "(unsaved)" in b.eval("document.querySelector('#clip-list li[data-seq=\"b\"]').textContent")
        (root / "manifest.csv").write_text(saved)
        press(b, "s")
        b.wait_for("document.body.dataset.saves === '3'")
        assert rows(root)[1]["touch_frame"] == "5" and rows(root)[1]["action"] == "drink"
        assert rows(root)[0]["touch_frame"] == "12" and rows(root)[2:] == [dict(zip(HEADER.split(","), r)) for r in
                                                                            csv.reader(text.splitlines()[3:])]

        # d: view frame 6, reload: the page comes back there; the list shows what is still missing
        (root / "frames" / "d" / "008.png").unlink()  # d now decodes 8 frames, not the manifest's 9
        b.click('#clip-list li[data-seq="d"]')
        shown(b, "d", 0)
        b.key(key="End", keycode=35)
        shown(b, "d", 8)
        b.wait_for("document.getElementById('status').textContent.endsWith("
                   "'frame 8 does not exist (the video decodes 8 frames)')")
        b.key(**LEFT, modifiers=SHIFT)
        shown(b, "d", 0)
        b.click("#next10")
        shown(b, "d", 8)
        b.key(**LEFT)
        b.key(**LEFT)
        shown(b, "d", 6)
        b.wait_for("document.body.dataset.stateSaved === 'd#6'")
        b.reload()
        b.wait_for("document.body.dataset.ready")
        shown(b, "d", 6)
        assert b.eval("document.getElementById('todo-count').textContent") == "1 of 4 clips still missing labels"
        need = b.eval("[...document.querySelectorAll('#clip-list li')].map(li => li.className + ':' + "
                      "li.querySelector('.need').textContent)")
        assert need == ["done:labelled", "done:labelled", "done:labelled", "missing current:needs action"]
        b.click('#clip-list li[data-seq="b"]')
        shown(b, "b", 0)
        assert b.eval("document.getElementById('touch-value').textContent") == "frame 5"
        assert b.eval("document.querySelector('#actions button.chosen').dataset.action") == "drink"
        b.click('#clip-list li[data-seq="d"]')
        shown(b, "d", 6)  # back where it was viewed
        press(b, "2")  # box's second action: lift
        press(b, "s")
        b.wait_for("document.body.dataset.saves === '1'")
        assert b.eval("document.getElementById('todo-count').textContent") == "0 of 4 clips still missing labels"
        steps = b.eval("annotator.stepTimes")
    from manipred.data.manifest import load_dataset

    recs = load_dataset(root).records  # the dataset loader takes the labelled manifest and its box files
    assert [(r.seq_id, r.action, r.touch_frame) for r in recs] == [("a", "lift", 12), ("b", "drink", 5),
                                                                   ("c", "drink", 3), ("d", "lift", 4)]
    print(f"\npage step-to-paint times (ms): median {np.median(steps):.1f}, max {max(steps):.1f} over {len(steps)}")
