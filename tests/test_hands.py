"""The learned hand tracker ``mediapipe`` (MediaPipe palm detection + landmarks, LiteRT) on the real clip
tests/data/box.mp4 against the reference boxes tests/data/box_hands.csv (how they were made: tests/data/NOTICE.md),
its no-hand handling, causality, and its pieces (anchors, NMS, rotated crop)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from manipred.core import registry
from manipred.features.tracking.evaluate import box_iou
from manipred.features.tracking.landmarks import crop_roi, landmarks_roi, roi_matrix
from manipred.features.tracking.palm import Palm, Roi, palm_roi, ssd_anchors, weighted_nms

from tests.conftest import BOX_MP4, REPO

REF = REPO / "tests" / "data" / "box_hands.csv"


@pytest.fixture(scope="module")
def frames():
    from manipred.data.video import iter_frames

    return list(iter_frames(BOX_MP4))


@pytest.fixture(scope="module")
def tracked(frames):
    """One causal pass of the default tracker over the whole clip: boxes, visible, landmarks, detections."""
    tr = registry.build("tracker", "mediapipe")
    boxes, visible, lms = [], [], []
    for f in frames:
        boxes.append(tr.step(f))
        visible.append(tr.hand_visible)
        lms.append(tr.landmarks)
    return np.array(boxes), np.array(visible), lms, tr.detections


def reference():
    ref = np.loadtxt(REF, delimiter=",", skiprows=1)
    return ref[:, 1:5], ref[:, 5].astype(bool), ref[:, 7].astype(bool)


@pytest.mark.slow  # the real tracker over all 455 frames of the real clip (the ``tracked`` fixture)
def test_real_clip_iou_against_reference(frames, tracked):
    """The learned tracker's goal: IoU > 0.5 on >= 90 % of the frames with a visible hand (measured 97.6 %, mean 0.83;
    camshift: 0 %). Broken on purpose once: landmarks mapped back from the crop without its rotation
    (``roi_matrix`` with angle 0 in ``HandLandmarker.__call__``) gave IoU > 0.5 on 43 % of frames and this
    failed. (An upright landmark region, angle 0 in ``landmarks_roi``, still passes: the detector recovers.)"""
    boxes, visible, _, _ = tracked
    ref, ref_visible, eye = reference()
    assert len(ref) == len(frames) == 455 and ref_visible.all()
    iou = box_iou(boxes, ref)
    assert (iou[ref_visible] > 0.5).mean() >= 0.9, (iou.mean(), (iou > 0.5).mean())
    assert (iou[eye] > 0.5).mean() >= 0.9  # the every-10th frames checked by eye
    assert iou.mean() > 0.7
    camshift = registry.build("tracker", "camshift")
    cs = np.array([camshift.step(f) for f in frames[:150]])
    assert (box_iou(cs, ref[:150]) > 0.5).mean() < 0.5  # the problem the learned tracker solves: camshift is off the hand


@pytest.mark.slow  # the real tracker over all 455 frames of the real clip (the ``tracked`` fixture)
def test_real_clip_hand_visible_and_landmarks(tracked):
    """The hand is in view in every frame of box.mp4: the tracker says so, and its landmarks lie on it.
    Hand centres read off frames 0/50/100/149 by eye (the camshift test's, 640×480 px) lie in the box."""
    boxes, visible, lms, detections = tracked
    assert visible.all()
    found = [t for t, lm in enumerate(lms) if lm is not None]
    assert len(found) >= 0.9 * len(lms)
    for t in found:
        lm = lms[t]
        assert lm.shape == (21, 3) and np.isfinite(lm).all()
        x0, y0, x1, y1 = boxes[t]
        assert (lm[:, 0] >= x0 - 1).all() and (lm[:, 0] <= x1 + 1).all()
        assert (lm[:, 1] >= y0 - 1).all() and (lm[:, 1] <= y1 + 1).all()
    for t, (x, y) in {0: (320, 35), 50: (310, 40), 100: (270, 45), 149: (215, 60)}.items():
        x0, y0, x1, y1 = boxes[t]
        assert x0 <= x <= x1 and y0 <= y <= y1, (t, boxes[t].round())
    assert detections < len(lms)  # tracked from the landmarks in between, not detected on every frame


def test_no_hand_holds_then_reports_not_visible(frames):
    """A hand, then 25 frames with no hand (a flat grey frame), then the hand again: the last box is held for
    hold_frames frames (hand_visible true), then hand_visible is false with the box still where the hand was
    -- never (0, 0) -- and the hand is found again when it returns. Broken on purpose once: returning
    zeros after the hold fails the 'where the hand was' check."""
    grey = np.full_like(frames[0], 127)
    seq = frames[:10] + [grey] * 25 + frames[10:20]
    tr = registry.build("tracker", {"name": "mediapipe", "hold_frames": 5})
    out = [(tr.step(f), tr.hand_visible, tr.hand_present) for f in seq]
    last = out[9][0]
    assert all(v for _, v, _ in out[:10])
    for i in range(10, 35):
        box, vis, present = out[i]
        assert not present
        np.testing.assert_allclose(box, last)  # held, not moved, not zeroed
        assert vis == (i - 10 < 5), (i, vis)
    assert all(v and p for _, v, p in out[36:]), [(v, p) for _, v, p in out[35:]]


def test_first_frames_without_hand_are_not_visible():
    tr = registry.build("tracker", "mediapipe")
    grey = np.full((480, 640, 3), 127, np.uint8)
    box = tr.step(grey)
    assert not tr.hand_visible and tr.landmarks is None
    np.testing.assert_allclose(box, [240, 160, 400, 320])  # the centred default box, not (0, 0)


def test_causal_and_deterministic(frames):
    """Frame t's box depends on frames <= t only, and the same frames give the same boxes."""
    tr = registry.build("tracker", "mediapipe")
    full = [tr.step(f) for f in frames[90:130]]
    tr.reset()
    prefix = [tr.step(f) for f in frames[90:110]]
    np.testing.assert_allclose(prefix, full[:20])


def test_cache_key_and_bad_arguments():
    from manipred.core.errors import ConfigError

    a = registry.build("tracker", "mediapipe")
    b = registry.build("tracker", {"name": "mediapipe", "hold_frames": 3})
    assert a.cache_key()["name"] == "mediapipe" and a.cache_key() != b.cache_key()
    with pytest.raises(ConfigError, match="min_presence must be in"):
        registry.build("tracker", {"name": "mediapipe", "min_presence": 2})
    with pytest.raises(ConfigError, match="hold_frames must be >= 0"):
        registry.build("tracker", {"name": "mediapipe", "hold_frames": -1})


def test_missing_runtime_names_the_extra(monkeypatch):
    """Without ai-edge-litert the tracker fails with one line naming the extra to install."""
    import builtins

    from manipred.core.errors import ConfigError

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("ai_edge_litert"):
            raise ImportError("no module")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ConfigError, match=r"pip install 'manipred\[hands\]'"):
        registry.build("tracker", "mediapipe")


# ------------------------------------------------------------------------------------------- pieces
def test_anchors_match_the_model_layout():
    a = ssd_anchors()
    assert a.shape == (2016, 2)
    np.testing.assert_allclose(a[0], [0.5 / 24, 0.5 / 24])
    np.testing.assert_allclose(a[1], a[0])  # 2 anchors per stride-8 cell
    np.testing.assert_allclose(a[2], [1.5 / 24, 0.5 / 24])  # then the next column (x fastest)
    np.testing.assert_allclose(a[1152], [0.5 / 12, 0.5 / 12])
    np.testing.assert_allclose(a[-1], [11.5 / 12, 11.5 / 12])


def test_weighted_nms_merges_overlaps():
    scores = np.array([0.9, 0.6, 0.8])
    boxes = np.array([[0, 0, 10, 10], [50, 50, 60, 60], [1, 0, 11, 10]], float)
    kps = np.zeros((3, 7, 2))
    out = weighted_nms(scores, boxes, kps, 0.3)
    assert len(out) == 2 and out[0][0] == pytest.approx(0.9)
    np.testing.assert_allclose(out[0][1], [0.8 / 1.7, 0, 10 + 0.8 / 1.7, 10])  # score-weighted mean
    np.testing.assert_allclose(out[1][1], [50, 50, 60, 60])


def test_rotated_crop_and_back():
    """The crop matrix maps crop pixels to frame pixels: a marked frame pixel shows up where the matrix says,
    and a vertical hand (wrist below the fingers) gives an upright region."""
    frame = np.zeros((200, 300, 3), np.uint8)
    frame[118:123, 178:183] = 255  # a white dot at (180, 120)
    roi = Roi(150.0, 100.0, 120.0, 120.0, math.radians(30))
    m = roi_matrix(roi)
    crop = crop_roi(frame, roi)[0]
    v, u = np.unravel_index(np.argmax(crop[..., 0]), crop.shape[:2])
    np.testing.assert_allclose(m[:, :2] @ [u, v] + m[:, 2], [180, 120], atol=2.0)
    lm = np.zeros((21, 3))
    lm[:, 0] = 100 + np.linspace(-10, 10, 21)
    lm[:, 1] = np.linspace(200, 100, 21)
    lm[0] = [100, 210, 0]  # wrist at the bottom
    assert abs(landmarks_roi(lm).angle) < 0.3
    palm = Palm(0.9, np.array([90.0, 90, 110, 110]), np.array([[100, 110], [0, 0], [100, 90]] + [[0, 0]] * 4, float))
    r = palm_roi(palm)
    assert abs(r.angle) < 1e-6 and r.cy < 100 and r.w == pytest.approx(52)  # shifted toward the fingers, 2.6×


def test_stream_record_says_when_the_hand_is_gone():
    """OnlinePredictor passes the tracker's hand_visible into each frame's JSON record and the overlay draws
    "NO HAND" instead of the label box (here the boxes tracker, with NaN hint rows after one box)."""
    from manipred.apps.online.overlay import OverlayRenderer
    from manipred.apps.online.predictor import OnlinePredictor

    class Uniform:
        has_force = False

        def reset(self):
            pass

        def step(self, feats, mask, n):
            return mask / mask.sum(), None

    pred = OnlinePredictor(Uniform(), registry.build("tracker", {"name": "boxes", "hold_frames": 1}),
                           registry.build("backbone", "hog"), ["box/a", "box/b"])
    frame = np.full((72, 96, 3), 90, np.uint8)
    nan = [np.nan] * 4
    recs = [pred.step(frame, hint=h) for h in ([30, 20, 60, 50], nan, nan)]
    assert [r.to_json()["hand_visible"] for r in recs] == [True, True, False]
    assert recs[2].to_json()["box"] == [30, 20, 60, 50]
    img = OverlayRenderer(pred.class_names, pred.fingers).render(frame, recs[2])
    assert img.shape[0] >= 72
