"""Patch cropping, the `boxes` tracker and the CamShift tracker (synthetic blob and the real box.mp4)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from manipred.core import registry
from manipred.core.errors import DataError
from manipred.features.tracking.camshift import CamShiftTracker
from manipred.features.tracking.evaluate import box_iou, evaluate_iou
from manipred.features.tracking.skin import skin_mask
from manipred.features.tracking.crop import crop_patch, crop_side

from tests.conftest import BOX_MP4  # noqa: E402
SKIN_BGR = (120, 150, 215)


# ------------------------------------------------------------------------------------------- crop
def coord_image(h=60, w=80) -> np.ndarray:
    """BGR image whose B channel is x and G channel is y (so a pixel says where it came from)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = np.arange(w)[None, :]
    img[..., 1] = np.arange(h)[:, None]
    img[..., 2] = 200
    return img


def test_crop_centre_and_rgb():
    img = coord_image()
    p = crop_patch(img, (30, 20, 40, 30), side=10, out_size=10)  # centre (35, 25): pixels 30..39, 20..29
    assert p.shape == (10, 10, 3) and p.dtype == np.uint8
    assert p[0, 0, 2] == 30 and p[-1, -1, 2] == 39  # RGB: B (x) is now the last channel
    assert p[0, 0, 1] == 20 and p[-1, -1, 1] == 29
    assert np.all(p[..., 0] == 200)


def test_crop_pads_at_borders():
    img = coord_image()
    p = crop_patch(img, (0, 0, 4, 4), side=20, out_size=20)  # centre (2, 2): 8 px off the top-left
    assert p.shape == (20, 20, 3)
    assert np.all(p[:9, :9, 2] == 0) and np.all(p[:9, :9, 1] == 0)  # replicated corner pixel (0, 0)
    assert p[10, 10, 2] == 2 and p[19, 19, 2] == 11
    q = crop_patch(img, (76, 56, 80, 60), side=20, out_size=20, border="constant")
    assert np.all(q[-5:, -5:] == 0)  # constant (black) padding off the bottom-right
    assert q[0, 0, 2] == 68 and q[0, 0, 0] == 200


def test_crop_resize_and_side():
    img = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    assert crop_patch(img, (100, 100, 200, 200), 224, 112).shape == (112, 112, 3)
    assert crop_patch(img, (100, 100, 200, 200), 50, 224).shape == (224, 224, 3)
    far = crop_patch(img, (-500, -500, -400, -400), 64, 32)  # off-frame box: clamped, still a patch
    assert far.shape == (32, 32, 3)
    assert crop_side((0, 0, 30, 80), fixed=224, scale=2.0) == 224
    assert crop_side((0, 0, 30, 80), fixed=None, scale=1.5) == 120
    assert crop_side((0, 0, 2, 2), fixed=None, scale=1.0) == 16  # min_side
    # crop speed (< 1 ms per 224-px patch) is measured by benchmarks/wallclock.py, not asserted here


# ------------------------------------------------------------------------------------------- boxes
def test_boxes_tracker_returns_hints_and_needs_them():
    tr = registry.build("tracker", "boxes")
    frame = np.zeros((48, 64, 3), np.uint8)
    np.testing.assert_array_equal(tr.step(frame, np.array([1, 2, 30, 40])), [1, 2, 30, 40])
    with pytest.raises(DataError, match="tracker 'boxes' needs box files: the manifest row has no 'boxes'"):
        tr.step(frame, None)
    assert tr.cache_key() == {"name": "boxes"}


# ------------------------------------------------------------------------------------------- camshift
def synthetic(T=60, W=320, H=240, jump_at=None, color=SKIN_BGR, seed=0, axes=(0.08, 0.12)):
    """A skin-coloured rotated ellipse moving over a full-colour blocky texture; GT = its bounding box."""
    rng = np.random.default_rng(seed)
    bg = cv2.resize(rng.integers(0, 256, (H // 8, W // 8, 3), dtype=np.uint8), (W, H),
                    interpolation=cv2.INTER_NEAREST)
    ax, ay, ang = W * axes[0], H * axes[1], 20
    th = np.deg2rad(ang)
    hw, hh = np.hypot(ax * np.cos(th), ay * np.sin(th)), np.hypot(ax * np.sin(th), ay * np.cos(th))
    frames, gt = [], []
    for t in range(T):
        cx = W * 0.25 + W * 0.5 * t / T
        cy = H * 0.5 + H * 0.2 * np.sin(2 * np.pi * t / T)
        if jump_at is not None and t >= jump_at:
            cx, cy = cx - W * 0.4, H - cy
        f = bg.copy()
        cv2.ellipse(f, (int(round(cx)), int(round(cy))), (int(ax), int(ay)), ang, 0, 360, color, -1)
        frames.append(np.clip(f + rng.normal(0, 6, f.shape), 0, 255).astype(np.uint8))
        gt.append([cx - hw, cy - hh, cx + hw, cy + hh])
    return frames, np.array(gt)


def test_box_iou():
    assert box_iou([0, 0, 10, 10], [0, 0, 10, 10]) == 1.0
    assert box_iou([0, 0, 10, 10], [5, 0, 15, 10]) == pytest.approx(1 / 3)
    assert box_iou([0, 0, 1, 1], [2, 2, 3, 3]) == 0.0


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_camshift_follows_blob(size):
    frames, gt = synthetic(W=size[0], H=size[1])
    tr = registry.build("tracker", "camshift")
    mean_none, per = evaluate_iou(tr, frames, gt, hints="none")  # skin-colour start
    assert mean_none > 0.8 and per.min() > 0.6, (mean_none, per.min())  # measured: 0.94 / 0.96 mean
    mean_first, _ = evaluate_iou(tr, frames, gt, hints="first")
    assert mean_first > 0.8


def test_camshift_redetects_after_jump():
    frames, gt = synthetic(jump_at=30)
    tr = CamShiftTracker()
    mean, per = evaluate_iou(tr, frames, gt)
    assert tr.redetections >= 1
    assert per[31:].min() > 0.5 and mean > 0.8, (mean, per[28:36])


def test_camshift_recovers_when_target_leaves_and_returns():
    frames, gt = synthetic(T=40)
    empty = synthetic(T=1, color=(255, 0, 0))[0][0]  # the texture with a blue (non-skin) blob
    seq = frames[:15] + [empty] * 5 + frames[20:]
    tr = CamShiftTracker()
    tr.reset()
    ious, lost = [], []
    for t, f in enumerate(seq):
        ious.append(float(box_iou(tr.step(f), gt[t])))
        lost.append(tr.lost)
    assert not any(lost[:15]) and any(lost[15:20]), lost  # noticed that the target is gone
    assert np.mean(ious[20:]) > 0.8 and min(ious[21:]) > 0.6, ious  # and picked it up again


def test_camshift_hint_on_non_skin_target():
    frames, gt = synthetic(color=(60, 200, 60), jump_at=30)  # green blob, started from the hint box
    mean, per = evaluate_iou(CamShiftTracker(), frames, gt, hints="first")
    assert per[:30].mean() > 0.7 and per[32:].mean() > 0.6, (per[:30].mean(), per[32:].mean())


def test_camshift_large_hinted_target():
    frames, gt = synthetic(axes=(0.2, 0.3))  # taller than max_size × H: the hint's size is allowed
    mean, _ = evaluate_iou(CamShiftTracker(), frames, gt, hints="first")
    assert mean > 0.75, mean


def test_camshift_cache_key_and_causality():
    a, b = CamShiftTracker(), CamShiftTracker(h_bins=30, size_smoothing=0.5)
    ka, kb = a.cache_key(), b.cache_key()
    assert ka["name"] == "camshift" and ka != kb and {"h_bins", "s_bins", "min_mass", "max_iter", "eps",
                                                      "size_smoothing", "work_width"} <= set(ka)
    frames, gt = synthetic(T=30)
    full = [a.step(f) for f in frames]
    a.reset()
    prefix = [a.step(f) for f in frames[:20]]  # the first 20 boxes do not depend on later frames
    np.testing.assert_allclose(prefix, full[:20])


# CamShift speed (targets < 2 ms at 320×240, < 5 ms at 640×480) is measured by benchmarks/wallclock.py.


def test_camshift_on_real_clip_stays_on_hand():
    """box.mp4: an arm comes in from the left holding a box; the hand moves left and down over 150 frames.
    Hand centres below were read off frames 0/50/100/149 by eye (640×480 px)."""
    from manipred.data.video import iter_frames

    hand = {0: (320, 35), 50: (310, 40), 100: (270, 45), 149: (215, 60)}
    tr = registry.build("tracker", "camshift")
    boxes, skin_frac = [], []
    for t, frame in zip(range(150), iter_frames(BOX_MP4)):
        box = tr.step(frame)  # no hint: skin-colour start
        boxes.append(box)
        if t in hand:
            x0, y0, x1, y1 = box.astype(int)
            skin_frac.append((skin_mask(frame[y0:y1, x0:x1]) > 0).mean())
    boxes = np.array(boxes)
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2
    for t, (x, y) in hand.items():
        x0, y0, x1, y1 = boxes[t]
        assert x0 <= x <= x1 and y0 <= y <= y1, f"frame {t}: hand at {(x, y)} outside box {boxes[t].round()}"
    assert np.all(centres[:, 1] < 240), "box left the upper half, where the arm is"
    assert centres[0, 0] - centres[149, 0] > 40, "box did not follow the hand leftwards"
    assert min(skin_frac) > 0.1, skin_frac
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    assert np.abs(np.diff(w)).max() < 20 and np.abs(np.diff(h)).max() < 20  # smoothed size: no jumps


@pytest.mark.slow
def test_camshift_tracks_hand_on_synthetic_set(tmp_path):
    """The procedural benchmark (tiny preset: 30 clips, 96×72): arm with bare forearm entering from the right,
    skin-coloured distractors, dark skin tones. Mean IoU vs the ground-truth hand box with a first-frame hint,
    measured 0.61 (the tracker without its hand steps, hand_refine=False: 0.45); no hint 0.46 (0.31)."""
    from manipred.data import synth
    from manipred.data.manifest import load_dataset, read_boxes
    from manipred.data.video import read_frames

    root = synth.generate("tiny", tmp_path / "tiny", progress=False)
    clips = [(read_frames(r.video, r.n_frames), read_boxes(r)) for r in load_dataset(root).records]
    assert len(clips) >= 20

    def mean_iou(tracker, hints):
        return float(np.concatenate([evaluate_iou(tracker, fr, gt, hints=hints)[1] for fr, gt in clips]).mean())

    new_first, old_first = mean_iou(CamShiftTracker(), "first"), mean_iou(CamShiftTracker(hand_refine=False), "first")
    assert new_first > 0.53 and new_first > old_first + 0.08, (new_first, old_first)
    new_none = mean_iou(CamShiftTracker(), "none")
    assert new_none > 0.40, new_none


# ------------------------------------------------------------------------------------------- no-hand rows
def test_boxes_tracker_holds_over_frames_without_a_box():
    """NaN hint rows (a box file's frames with no hand): the last box is held for hold_frames frames with
    hand_visible true, then hand_visible turns false (box still held); before any box: the centred default.
    Broken on purpose once: returning the NaN row itself (no hold) made this test fail."""
    tr = registry.build("tracker", {"name": "boxes", "hold_frames": 2})
    frame = np.zeros((60, 90, 3), np.uint8)
    nan = np.full(4, np.nan)
    out = [(tr.step(frame, h), tr.hand_visible) for h in (nan, [10, 10, 30, 40], nan, nan, nan, [12, 11, 31, 41])]
    np.testing.assert_allclose(out[0][0], [35, 20, 55, 40])
    assert not out[0][1] and out[1][1]
    for i in (2, 3, 4):
        np.testing.assert_allclose(out[i][0], [10, 10, 30, 40])
    assert [v for _, v in out[2:]] == [True, True, False, True]
    with pytest.raises(DataError, match="nor a NaN row"):
        tr.step(frame, [1, np.nan, 3, 4])


def test_crop_of_a_box_with_no_hand_is_the_centre():
    img = coord_image()
    nan = [np.nan] * 4
    assert crop_side(nan, None, 1.5, frame_shape=img.shape) == 30  # 1.5 × the centred box (20 px)
    p = crop_patch(img, nan, side=10, out_size=10)
    assert p[0, 0, 2] == 35 and p[0, 0, 1] == 25  # centred on (40, 30)
    with pytest.raises(ValueError, match="not finite"):
        crop_side(nan, None, 1.5)
