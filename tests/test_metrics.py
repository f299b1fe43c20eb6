"""The evaluator on small hand-computed cases."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from manipred.core.contract import SequencePrediction
from manipred.core.errors import ConfigError
from manipred.evaluation import EvalConfig, aggregate, decision_frame, entropy, evaluate, video_scores
from manipred.evaluation.scores import aligned_axis, aligned_indices

CLASSES = ["cup/drink", "cup/pound", "sponge/wash", "sponge/wipe"]


def probs_from(labels, p=0.9, C=len(CLASSES)):
    """One row per frame: ``p`` on the given class, the rest spread over the other classes."""
    out = np.full((len(labels), C), (1 - p) / (C - 1))
    out[np.arange(len(labels)), labels] = p
    return out


def seq(labels, target, touch=-1, mask=None, p=0.9, sid="s", **kw):
    return SequencePrediction(sid, probs_from(labels, p), target, CLASSES, touch_frame=touch, mask=mask, **kw)


def strict_json(m):
    json.dumps(m, allow_nan=False)  # raises on NaN / numpy types
    return m


# --------------------------------------------------------------------------------------------- building blocks

def test_video_scores_linear_weighting_changes_the_class():
    probs = np.array([[1.0, 0.0], [0.6, 0.4], [0.1, 0.9]])
    assert probs.mean(0).argmax() == 0  # unweighted mean: [0.567, 0.433] -> class 0
    s = video_scores(probs)  # weights 1, 2, 3 (/6)
    np.testing.assert_allclose(s, [2.5 / 6, 3.5 / 6])
    assert s.argmax() == 1
    # masking the last frame leaves weights 1, 2 (/3)
    np.testing.assert_allclose(video_scores(probs, np.array([1, 1, 0], bool)), [2.2 / 3, 0.8 / 3])


def test_entropy_handles_exact_zeros():
    with np.errstate(all="raise"):
        h = entropy(np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.25, 0.25, 0.5]]))
    np.testing.assert_allclose(h, [0.0, math.log(2), 1.5 * math.log(2)])


def test_decision_frame_stability_rule():
    # labels A A B B B B B B, top prob .9 .9 .7 .7 .5 .8 .8 .9; k=3, tau=.6
    labels = [0, 0, 1, 1, 1, 1, 1, 1]
    tops = [0.9, 0.9, 0.7, 0.7, 0.5, 0.8, 0.8, 0.9]
    probs = np.vstack([probs_from([lab], p)[0] for lab, p in zip(labels, tops)])
    assert decision_frame(probs, 3, 0.6) == 7  # streak broken at frame 4 (0.5 < tau): 5, 6, 7
    assert decision_frame(probs, 2, 0.6) == 1
    assert decision_frame(probs, 1, 0.95) is None
    mask = np.ones(8, bool)
    mask[4] = False  # a masked frame neither breaks nor extends the streak: 2, 3, 5
    assert decision_frame(probs, 3, 0.6, mask) == 5
    assert decision_frame(probs, 9, 0.0) is None


def test_aligned_resampling_indices():
    # T=10, touch=4: before floor(i*4/2) = 0, 2; after 4 + floor(j*5/2 + .5) = 4, 7, 9
    np.testing.assert_array_equal(aligned_indices(10, 4, 2, 3), [0, 2, 4, 7, 9])
    np.testing.assert_array_equal(aligned_indices(6, 0, 2, 3), [-1, -1, 0, 3, 5])
    np.testing.assert_allclose(aligned_axis(2, 3), [-1.0, -0.5, 0.0, 0.5, 1.0])


# ------------------------------------------------------------------------------------------------ evaluate

def test_acc_frame_per_sequence_vs_pooled_with_masks_and_lengths():
    a = seq([0, 1, 1, 0], 0, mask=np.array([1, 1, 0, 1], bool), sid="a")  # valid correct 1,0,1 -> 2/3
    b = seq([2, 2], 2, sid="b")  # 1.0
    m = strict_json(evaluate([a, b]))
    assert m["acc_frame"] == pytest.approx((2 / 3 + 1) / 2)
    assert m["acc_frame_pooled"] == pytest.approx(4 / 5)
    assert m["n_frames"] == 5 and m["n_sequences"] == 2
    # video: a's weights on valid frames 1, 2, 4 -> class 0 gets (1*.9 + 4*.9)... > class 1 -> right
    assert m["acc_video"] == 1.0
    assert m["per_object"]["cup"]["acc_frame"] == pytest.approx(2 / 3)
    assert m["per_object"]["sponge"]["acc_video"] == 1.0
    assert list(m["per_action"]) == ["cup/drink", "sponge/wash"]
    assert m["per_action"]["cup/drink"]["n_frames"] == 3
    assert m["chance"] == pytest.approx(0.5) and m["chance_all_classes"] == pytest.approx(0.25)


def test_acc_video_micro_and_macro():
    seqs = [seq([0, 0], 0, sid="1"), seq([0, 0], 0, sid="2"), seq([1, 1], 0, sid="3"), seq([1, 1], 1, sid="4")]
    m = evaluate(seqs)
    assert m["acc_video"] == pytest.approx(3 / 4)
    assert m["acc_video_macro"] == pytest.approx((2 / 3 + 1) / 2)  # the paper's Avg. over classes
    assert m["per_object"]["cup"]["acc_video_macro"] == pytest.approx((2 / 3 + 1) / 2)


def test_acc_curve_aligned_at_touch():
    cfg = EvalConfig(curve_points_before=2, curve_points_after=3)
    s1 = seq([1] * 5 + [0] * 5, 0, touch=4, sid="s1")  # sampled frames 0 2 4 7 9 -> 0 0 0 1 1
    s2 = seq([0] * 6, 0, touch=0, sid="s2")  # no before part; after frames 0 3 5 -> 1 1 1
    s3 = seq([1] * 4, 0, sid="s3")  # no touch frame: excluded
    m = strict_json(evaluate([s1, s2, s3], cfg))
    c = m["acc_curve"]
    assert c["x"] == [-1.0, -0.5, 0.0, 0.5, 1.0] and c["touch_index"] == 2
    assert c["mean"] == pytest.approx([0.0, 0.0, 0.5, 1.0, 1.0])
    assert c["count"] == [1, 1, 2, 2, 2]
    assert c["n_sequences"] == 2 and c["n_excluded_no_touch"] == 1
    assert c["per_action"]["cup/drink"] == pytest.approx([0.0, 0.0, 0.5, 1.0, 1.0])
    e = m["entropy_curve"]
    assert e["unit"] == "nats" and e["count"] == [1, 1, 2, 2, 2]
    h = entropy(probs_from([0]))[0]
    assert e["mean"] == pytest.approx([h] * 5)
    assert e["mean_norm"] == pytest.approx([h / math.log(2)] * 5)  # the object has 2 classes here


def test_acc_curve_masked_points_do_not_count():
    cfg = EvalConfig(curve_points_before=2, curve_points_after=3)
    mask = np.ones(10, bool)
    mask[7] = False
    m = evaluate([seq([1] * 5 + [0] * 5, 0, touch=4, mask=mask)], cfg)
    assert m["acc_curve"]["mean"] == [0.0, 0.0, 0.0, None, 1.0]
    assert m["acc_curve"]["count"] == [1, 1, 1, 0, 1]


def test_acc_at_touch_clamps_and_counts():
    # T=10, touch 2: -10 -> frame 0 (clamped), 0 -> 2, +10 -> 9 (clamped), +25 -> 9 (clamped)
    labels = [1, 1, 0, 1, 1, 1, 1, 1, 1, 0]
    s1 = seq(labels, 0, touch=2, sid="a")
    s2 = seq([0] * 40, 0, touch=12, sid="b")  # all in range, all right
    s3 = seq([0] * 5, 0, sid="c")  # no touch
    at = strict_json(evaluate([s1, s2, s3]))["acc_at_touch"]
    assert at["offsets"] == [-10, 0, 10, 25]
    assert at["all"] == {"-10": 0.5, "0": 1.0, "10": 1.0, "25": 1.0}
    assert at["n"] == {"-10": 2, "0": 2, "10": 2, "25": 2}
    assert at["n_clamped"] == {"-10": 1, "0": 0, "10": 1, "25": 1}
    assert at["n_excluded_no_touch"] == 1
    assert at["per_object"]["cup"]["-10"] == 0.5


def test_auc_observed():
    # T=8, P=4: fractions .25 .5 .75 1 -> frames 1 3 5 7; right from frame 4 on -> 0 0 1 1
    m = evaluate([seq([1] * 4 + [0] * 4, 0)], EvalConfig(observed_points=4))
    assert m["acc_observed_curve"]["x"] == [0.25, 0.5, 0.75, 1.0]
    assert m["acc_observed_curve"]["mean"] == [0.0, 0.0, 1.0, 1.0]
    assert m["auc_observed"] == pytest.approx(0.5)


def test_earliness_hm_and_time_to_reliable():
    cfg = EvalConfig(stable_frames=3, stable_prob=0.6)
    a = seq([1, 0, 0, 0, 0, 0, 0, 0, 0, 0], 0, touch=2, sid="a")  # decided at 3 (right): earliness .4, ttr +1
    b = seq([2] * 5, 3, touch=1, sid="b")  # decided at 2 (wrong): earliness .6, ttr +1
    c = seq([3] * 4, 3, touch=0, p=0.5, sid="c")  # never decided: last label right, earliness 1
    d = seq([1, 1, 1, 1], 1, sid="d")  # decided at 2 (right), earliness .75, no touch
    m = strict_json(evaluate([a, b, c, d], cfg))
    acc, e = 3 / 4, (0.4 + 0.6 + 1.0 + 0.75) / 4
    assert m["decision"]["acc"] == pytest.approx(acc)
    assert m["earliness"] == pytest.approx(e)
    assert m["hm"] == pytest.approx(2 * acc * (1 - e) / (acc + 1 - e))
    assert m["decision"]["fraction_decided"] == pytest.approx(3 / 4)
    t = m["time_to_reliable"]
    assert t["n"] == 2 and t["mean"] == 1.0 and t["median"] == 1.0
    assert t["n_never_decided"] == 1 and t["n_excluded_no_touch"] == 1 and t["n_correct"] == 1
    assert sum(t["histogram"]["counts"]) == 2
    edges = t["histogram"]["edges"]
    i = int(np.searchsorted(edges, 1.0, side="right")) - 1
    assert t["histogram"]["counts"][i] == 2
    assert t["per_object"]["cup"]["mean"] == 1.0 and t["per_object"]["sponge"]["n_never_decided"] == 1


def test_confusion_per_object_with_other():
    seqs = [seq([0, 0], 0, sid="1"), seq([1, 1], 0, sid="2"), seq([1, 1], 1, sid="3"),
            seq([2, 2], 1, sid="4"),  # cup/pound predicted as sponge/wash -> "other"
            seq([3, 3], 2, sid="5"), seq([2, 2], 2, sid="6")]
    conf = strict_json(evaluate(seqs))["confusion"]
    assert conf["cup"]["classes"] == ["cup/drink", "cup/pound"]
    assert conf["cup"]["matrix"] == [[1, 1], [0, 1]]
    assert conf["cup"]["other"] == [0, 1]
    assert conf["cup"]["normalized"] == [[0.5, 0.5], [0.0, 0.5]]
    assert conf["sponge"]["matrix"] == [[1, 1], [0, 0]]
    assert conf["sponge"]["normalized"][1] == [None, None]


def test_restricted_per_object_probs_with_zeros():
    p = np.array([[0.7, 0.3, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    s = SequencePrediction("z", p, 0, CLASSES, touch_frame=1)
    m = strict_json(evaluate([s], EvalConfig(curve_points_before=1, curve_points_after=2)))
    assert m["acc_frame"] == 1.0
    assert m["entropy_curve"]["mean"][-1] == 0.0
    h = -(0.7 * math.log(0.7) + 0.3 * math.log(0.3))
    assert m["entropy_curve"]["mean"][0] == pytest.approx(h)
    assert m["entropy_curve"]["mean_norm"][0] == pytest.approx(h / math.log(2))


def test_force_metrics_per_finger_and_action():
    t1 = np.zeros((3, 4))
    f1 = t1 + np.array([0.1, 0.2, 0.0, 0.0])
    f1[2] = 0.9  # masked frame: ignored
    t2 = np.full((1, 4), 0.5)
    f2 = t2 + np.array([0.0, 0.0, 0.3, -0.1])
    a = seq([0, 0, 0], 0, mask=np.array([1, 1, 0], bool), forces=f1, forces_true=t1, sid="a")
    b = seq([2], 2, forces=f2, forces_true=t2, sid="b")
    m = strict_json(evaluate([a, b]))
    # valid rows: a0, a1 (errors .1 .2 0 0), b0 (0 0 .3 -.1)
    assert m["force_mae_per_finger"] == pytest.approx({"ring": 0.2 / 3, "middle": 0.4 / 3, "pointer": 0.1,
                                                       "thumb": 0.1 / 3})
    assert m["force_mae"] == pytest.approx((0.6 + 0.4) / 12)
    assert m["force_rmse"] == pytest.approx(math.sqrt((2 * (0.01 + 0.04) + 0.09 + 0.01) / 12))
    assert m["force_mae_per_action"] == pytest.approx({"cup/drink": 0.6 / 8, "sponge/wash": 0.4 / 4})
    P = np.vstack([f1[:2], f2]).ravel()
    Y = np.vstack([t1[:2], t2]).ravel()
    assert m["force_r"] == pytest.approx(np.corrcoef(P, Y)[0, 1])
    assert m["force_n_frames"] == 3 and m["force_n_sequences"] == 2
    assert m["force_r_per_finger"]["ring"] is not None
    assert "force_mae" not in evaluate([seq([0], 0)])


def test_unlabelled_and_empty_sequences():
    ok = seq([0, 0], 0, sid="ok")
    unl = seq([0, 0], -1, sid="unl")
    empty = seq([0, 0], 0, mask=np.zeros(2, bool), sid="empty")
    m = strict_json(evaluate([ok, unl, empty]))
    assert m["n_sequences"] == 3 and m["n_sequences_labelled"] == 1 and m["n_sequences_empty"] == 1
    assert m["acc_frame"] == 1.0


def test_config_is_validated():
    with pytest.raises(ConfigError):
        EvalConfig(stable_frames=0)
    with pytest.raises(ConfigError):
        EvalConfig(stable_prob=1.5)


def test_aggregate_is_the_mean_over_folds():
    cfg = EvalConfig(curve_points_before=2, curve_points_after=3)
    f1 = evaluate([seq([1] * 5 + [0] * 5, 0, touch=4, sid="a"), seq([2, 2], 2, sid="b")], cfg)
    f2 = evaluate([seq([0] * 10, 0, touch=4, sid="c"), seq([3, 3], 2, sid="d")], cfg)
    ag = strict_json(aggregate([f1, f2]))
    assert ag["n_folds"] == 2
    for k in ("acc_frame", "acc_video", "earliness", "hm", "auc_observed"):
        assert ag[k] == pytest.approx((f1[k] + f2[k]) / 2)
        assert ag["std"][k] == pytest.approx(abs(f1[k] - f2[k]) / 2)
    assert ag["acc_curve"]["mean"] == pytest.approx([(x + y) / 2 for x, y in zip(f1["acc_curve"]["mean"],
                                                                                 f2["acc_curve"]["mean"])])
    assert ag["acc_curve"]["x"] == f1["acc_curve"]["x"]
    assert ag["per_action"]["sponge/wash"]["acc_video"] == pytest.approx(0.5)
    assert ag["confusion"]["cup"]["classes"] == ["cup/drink", "cup/pound"]
    assert ag["totals"]["n_sequences"] == 4
    # None (not computable) in one fold is skipped
    assert aggregate([{"a": None, "b": [1.0, None]}, {"a": 2.0, "b": [3.0, 4.0]}])["a"] == 2.0
    assert aggregate([{"b": [1.0, None]}, {"b": [3.0, 4.0]}])["b"] == [2.0, 4.0]
