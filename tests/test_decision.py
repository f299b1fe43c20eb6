"""Decision rules on hand-made probability sequences, streaming == offline, tuning, calibration, curve, HM, ECE."""
from __future__ import annotations

import numpy as np
import pytest

from manipred.core import registry
from manipred.core.contract import SequencePrediction
from manipred.decision import build
from manipred.decision.calibration import fit_temperature
from manipred.decision.outcomes import Precomputed, outcomes, summary
from manipred.decision.tuning import TuningConfig, tune
from manipred.core.errors import ConfigError
from manipred.evaluation import evaluate
from manipred.evaluation.decisions import curve_auc, ece

NAMES = ["a/x", "a/y", "a/z"]


def rows(*tops, label=0, C=3):
    """Rows with top probability ``tops[t]`` on ``label`` and the rest spread evenly."""
    out = np.full((len(tops), C), 0.0)
    for t, p in enumerate(tops):
        out[t] = (1 - p) / (C - 1)
        out[t, label] = p
    return out


def seq(probs, target, sid="s", obj="a"):
    return SequencePrediction(sid, probs, target, NAMES, touch_frame=-1, meta={"object": obj})


# ------------------------------------------------------------------------------------- hand-made sequences
def test_registered():
    assert set(registry.names("decision")) >= {"stable", "threshold", "teaser"}


def test_stable_rule_hand_computed():
    p = rows(0.6, 0.7, 0.4, 0.8, 0.9, 0.85)
    r = build({"name": "stable", "k": 2, "threshold": 0.6})
    assert r.decide(p).frame == 1 and r.decide(p).label == 0  # 0.6, 0.7 (>= 0.6 both)
    assert build({"name": "stable", "k": 3, "threshold": 0.6}).decide(p).frame == 5  # 0.4 breaks at 2: 3, 4, 5
    assert build({"name": "stable", "k": 1, "threshold": 0.95}).decide(p).frame is None
    d = build({"name": "stable", "k": 1, "threshold": 0.95}).decide(p)
    assert d.label == 0  # never committed: the last valid frame's label


def test_threshold_top_margin_entropy_hand_computed():
    """Hand-computed confidences. Broken on purpose once (margin = top minus the *smallest* probability): the
    margin assertion failed (frame 1 instead of 2)."""
    p = rows(0.6, 0.7, 0.4, 0.8, 0.9, 0.85)
    assert build({"name": "threshold", "k": 2, "threshold": 0.75}).decide(p).frame == 4  # 0.8, 0.9
    m = np.array([[0.5, 0.3, 0.2], [0.6, 0.4, 0.0], [0.7, 0.2, 0.1], [0.3, 0.6, 0.1]])
    # margins 0.2, 0.2, 0.5, 0.3
    r = build({"name": "threshold", "confidence": "margin", "k": 1, "threshold": 0.4})
    assert (r.decide(m).frame, r.decide(m).label) == (2, 0)
    assert build({"name": "threshold", "confidence": "margin", "k": 2, "threshold": 0.25}).decide(m).frame is None
    # entropy: 1 - H / log(m), m = classes with p > 0: [.5,.5,0] -> 0; [.9,.1,0] -> 1 - 0.3251/0.6931 = 0.531
    e = np.array([[0.5, 0.5, 0.0], [0.9, 0.1, 0.0], [0.9, 0.1, 0.0], [1.0, 0.0, 0.0]])
    conf = build({"name": "threshold", "confidence": "entropy", "k": 1, "threshold": 0.5}).scores(e)[1]
    np.testing.assert_allclose(conf, [0.0, 0.530999, 0.530999, 1.0], atol=1e-5)
    assert build({"name": "threshold", "confidence": "entropy", "k": 2, "threshold": 0.5}).decide(e).frame == 2
    assert build({"name": "threshold", "confidence": "entropy", "k": 2, "threshold": 0.6}).decide(e).frame is None


def test_time_gate_hand_computed():
    """``min_frames``: commit only once that many frames (valid or not) have been seen; the streak builds up
    before the gate. Broken on purpose once (gate compared with the frame index, ``t >= min_frames``): the
    first assertion failed (frame 3 instead of 1), and so did the fast-path test below."""
    p = rows(0.9, 0.9, 0.3, 0.9, 0.9, 0.9)
    r = build({"name": "threshold", "k": 1, "threshold": 0.8, "min_frames": 2})
    assert r.decide(p).frame == 1  # frame 1 is the 2nd frame seen
    assert r.with_params(min_frames=3).decide(p).frame == 3  # frame 2 (0.3) is below the threshold
    assert r.with_params(k=2, min_frames=5).decide(p).frame == 4  # streak 3, 4 (built before the gate)
    assert r.with_params(min_frames=7).decide(p).frame is None  # the gate is past the end: never committed
    assert r.with_params(min_frames=3).decide(p, mask=np.array([1, 1, 0, 0, 1, 1], bool)).frame == 4
    assert build({"name": "stable", "k": 2, "threshold": 0.5, "min_frames": 4}).decide(p).frame == 4
    # k and threshold given, min_frames left out (a checkpoint from before the gate): no gate, nothing to tune
    old = build({"name": "threshold", "k": 1, "threshold": 0.8})
    assert old.min_frames == 0 and not old.needs_tuning and build("threshold").min_frames is None


def test_label_change_breaks_streak_and_mask_skips():
    p = np.vstack([rows(0.9, label=0), rows(0.9, 0.9, label=1)])
    r = build({"name": "threshold", "k": 2, "threshold": 0.8})
    assert (r.decide(p).frame, r.decide(p).label) == (2, 1)
    q = rows(0.9, 0.2, 0.9)
    assert r.decide(q).frame is None
    assert r.decide(q, mask=np.array([True, False, True])).frame == 2  # a masked frame neither breaks nor counts


def test_temperature_changes_confidence_not_labels():
    p = np.array([[0.8, 0.2, 0.0], [0.8, 0.2, 0.0]])
    r = build({"name": "threshold", "k": 1, "threshold": 0.7})
    assert r.decide(p).frame == 0
    hot = r.with_params(temperature=2.0)  # sqrt(.8) / (sqrt(.8) + sqrt(.2)) = 2/3 < 0.7
    np.testing.assert_allclose(hot.scores(p)[1], [2 / 3, 2 / 3])
    assert hot.decide(p).frame is None and (hot.scores(p)[0] == r.scores(p)[0]).all()


def test_teaser_hand_set_second_tier():
    """conf = sigmoid(10 * top - 7): top .8 -> .731 (accept at .5), top .6 -> .269."""
    r = build({"name": "teaser", "k": 2, "threshold": 0.5, "weights": [10, 0, 0, 0], "bias": -7})
    p = rows(0.6, 0.8, 0.6, 0.8, 0.8)
    np.testing.assert_allclose(r.scores(p)[1], 1 / (1 + np.exp(-(10 * p.max(1) - 7))))
    assert r.decide(p).frame == 4
    assert r.with_params(k=1).decide(p).frame == 1


def test_untuned_rule_refuses_to_decide():
    with pytest.raises(ConfigError, match="not set and not tuned"):
        build("threshold").decide(rows(0.9))
    with pytest.raises(ConfigError, match="confidence"):
        build({"name": "threshold", "confidence": "mode"})
    with pytest.raises(ConfigError, match="no argument"):
        build({"name": "stable", "tau": 0.5})


# ------------------------------------------------------------------------------------- streaming == offline
SPECS = [{"name": "stable", "k": 3, "threshold": 0.4},
         {"name": "threshold", "confidence": "top", "k": 2, "threshold": 0.5, "min_frames": 9},
         {"name": "threshold", "confidence": "top", "k": 2, "threshold": 0.6, "temperature": 1.7},
         {"name": "threshold", "confidence": "margin", "k": 3, "threshold": 0.3},
         {"name": "threshold", "confidence": "entropy", "k": 1, "threshold": 0.35},
         {"name": "teaser", "k": 2, "threshold": 0.55, "weights": [2.0, 1.0, 0.5, 1.5], "bias": -1.0,
          "mean": [0.5, 0.3, 0.3, 0.5], "scale": [0.2, 0.2, 0.2, 0.3], "t_ref": 20.0}]


@pytest.mark.parametrize("spec", SPECS, ids=[f"{s['name']}-{i}" for i, s in enumerate(SPECS)])
def test_streaming_equals_offline(spec):
    """Frame-by-frame ``stream().update`` vs ``decide`` on random sequences with masks. Broken on purpose once
    (the stream passed t0=0 to every row, so TEASER's elapsed-time feature stayed at the first frame's): the
    teaser case failed."""
    rule = build(spec)
    rng = np.random.default_rng(7)
    decided = 0
    for trial in range(80):
        T, C = int(rng.integers(1, 50)), int(rng.integers(2, 6))
        logits = rng.normal(scale=rng.uniform(0.5, 4), size=(T, C)) + rng.normal(scale=3, size=C)
        probs = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
        mask = rng.random(T) > 0.2 if trial % 2 else None
        s = rule.stream()
        seen = [s.update(probs[t], True if mask is None else bool(mask[t])) for t in range(T)]
        want = rule.decide(probs, mask)
        assert (s.frame, s.result().label) == (want.frame, want.label)
        assert seen == [want.frame is not None and t >= want.frame for t in range(T)]  # sticky, on at the frame
        decided += want.frame is not None
    assert 10 < decided < 80  # both outcomes occur


@pytest.mark.parametrize("spec", SPECS, ids=[f"{s['name']}-{i}" for i, s in enumerate(SPECS)])
def test_tuning_fast_path_equals_decide(spec):
    """``Precomputed`` (the vectorised streak the tuner and the curve use) == ``rule.decide`` (the streaming
    code) for every (k, threshold, min_frames) on random sequences with masks. Broken on purpose once (a
    below-threshold frame did not reset the streak's label, so an equal label after it continued the run):
    every case failed."""
    rule = build(spec)
    rng = np.random.default_rng(3)
    preds = []
    for i in range(40):
        T, C = int(rng.integers(1, 40)), 3
        logits = rng.normal(scale=rng.uniform(0.5, 4), size=(T, C)) + rng.normal(scale=2, size=C)
        mask = rng.random(T) > 0.25 if i % 3 else np.ones(T, bool)
        preds.append(SequencePrediction(f"r{i}", np.exp(logits) / np.exp(logits).sum(1, keepdims=True),
                                        int(rng.integers(0, 3)), NAMES, mask=mask))
    pre = Precomputed(rule, preds)
    for k in (1, 2, 4):
        for th in (0.0, 0.45, 0.7, 0.95):
            for gate in (0, 3, 12):
                r = rule.with_params(k=k, threshold=th, min_frames=gate)
                want = [(o.frame, o.label, o.correct, o.earliness) for o in outcomes(r, preds)]
                assert [(o.frame, o.label, o.correct, o.earliness) for o in pre.outcomes(r)] == want
                c, e, d = pre.arrays(r)
                assert c.tolist() == [w[2] for w in want] and e.tolist() == pytest.approx([w[3] for w in want])


# ------------------------------------------------------------------------------------- HM, curve, ECE
def test_hm_and_curve_hand_computed():
    """Two sequences, the stable rule with k=1. a (T=4, right): tops .6 .9 .9 .9; b (T=5, wrong label 1):
    tops .5 .5 .5 .95 .95. tau=.55: a at 0 (e=.25, right), b at 3 (e=.8, wrong) -> acc .5, e .525,
    hm = 2*.5*.475/(.5+.475) = .48718. tau=.92: a never (e=1, last label right), b at 3 -> acc .5, e .9."""
    a = seq(rows(0.6, 0.9, 0.9, 0.9), 0, "a")
    b = seq(rows(0.5, 0.5, 0.5, 0.95, 0.95, label=1), 0, "b")
    rule = build({"name": "stable", "k": 1, "threshold": 0.55})
    m = evaluate([a, b], rule=rule)
    assert m["decision"]["acc"] == pytest.approx(0.5) and m["earliness"] == pytest.approx(0.525)
    assert m["hm"] == pytest.approx(2 * 0.5 * 0.475 / 0.975)
    assert m["decision"]["rule"] == rule.spec()
    c = m["decision_curve"]
    assert c["param"] == "threshold" and c["values"][0] == 0.0 and c["values"][-1] == 1.0 and len(c["values"]) == 21
    i = c["values"].index(0.95)  # a never (last frame right, e 1), b at 3 (e .8, wrong)
    assert (c["acc"][i], c["earliness"][i]) == (pytest.approx(0.5), pytest.approx(0.9))
    i0 = c["values"].index(0.0)  # both at frame 0: a right (e .25), b: label 1 (tops .5 on class 1) wrong (e .2)
    assert (c["acc"][i0], c["earliness"][i0]) == (pytest.approx(0.5), pytest.approx(0.225))
    assert c["auc"] == pytest.approx(curve_auc(c["earliness"], c["acc"]))
    assert set(c["per_object"]) == {"a"}


def test_curve_auc_hand_computed():
    # points (.2, .5), (.6, 1): flat .5 on [0,.2] = .1, trapezoid .3, flat 1 on [.6, 1] = .4
    assert curve_auc([0.6, 0.2], [1.0, 0.5]) == pytest.approx(0.8)
    assert curve_auc([0.5, 0.5], [0.2, 0.6]) == pytest.approx(0.4)  # equal earliness: mean accuracy
    assert curve_auc([], []) is None


def test_ece_hand_computed():
    # frames: conf .9 right, conf .6 wrong -> (|.9 - 1| + |.6 - 0|) / 2 = .35
    s = SequencePrediction("e", np.array([[0.9, 0.1], [0.4, 0.6]]), 0, ["a/x", "a/y"])
    assert ece([s]) == pytest.approx(0.35)
    assert evaluate([s], rule=build({"name": "stable", "k": 1, "threshold": 0.5}))["ece"] == pytest.approx(0.35)


# ------------------------------------------------------------------------------------- tuning, calibration
def _train_set(n=30, seed=0):
    """Sequences whose argmax becomes right and confident over time (earlier frames are noisy)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        T, y = int(rng.integers(15, 30)), int(rng.integers(0, 3))
        t = np.arange(T)[:, None] / T
        logits = rng.normal(scale=1.0, size=(T, 3)) + 4 * t * np.eye(3)[y]
        out.append(seq(np.exp(logits) / np.exp(logits).sum(1, keepdims=True), y, f"t{i}"))
    return out


@pytest.fixture(scope="module")
def brute_force():
    """12 training sequences and the summary of every candidate of the threshold rule, each scored with
    ``decide`` sequence by sequence (~1600 candidates: computed once for the objectives below)."""
    preds = _train_set(12)
    rule = build("threshold")
    return preds, [summary(outcomes(rule.with_params(**c), preds)) for c in rule.candidates(preds)]


@pytest.mark.parametrize("objective,alpha", [("hm", 0.5), ("cost", 0.8), ("cost", 0.2)])
def test_tuning_picks_the_best_candidate(brute_force, objective, alpha):
    """Brute force over the rule's candidates (each scored with ``decide``) agrees with ``tune``. Broken on
    purpose once (the cost sign flipped, so the worst setting won): the cost cases failed."""
    preds, summaries = brute_force
    cfg = TuningConfig(objective=objective, alpha=alpha, select="best")
    tuned, info = tune(build("threshold"), preds, cfg)
    def score(s):  # written out here, independent of TuningConfig.score_of
        return s["hm"] if objective == "hm" else -(alpha * (1 - s["acc"]) + (1 - alpha) * s["earliness"])

    scores = [score(s) for s in summaries]
    assert score(summary(outcomes(tuned, preds))) == pytest.approx(max(scores))
    assert score(info["on_tuning_data"]) == pytest.approx(max(scores))
    assert info["n_candidates"] == len(scores) and not tuned.needs_tuning
    assert tune(build("threshold"), preds, cfg)[0].spec() == tuned.spec()  # deterministic


def test_conservative_selection_picks_the_latest_near_best():
    """``select: conservative``: of the candidates within ``tolerance`` bootstrap standard errors of the best
    objective, the one with the highest earliness (brute force with ``decide``). tolerance 0 keeps the best
    (up to exact ties); a huge tolerance admits every candidate, so the latest of all wins (here: never
    commit). Broken on purpose once (the earliest instead of the latest in the band): the band assertion
    failed (earliness 0.279 instead of 0.327)."""
    preds = _train_set(40)
    rule = build("threshold")
    outs = [(summary(outcomes(rule.with_params(**c), preds)), c) for c in rule.candidates(preds)]
    best = max(s["hm"] for s, _ in outs)
    for tol in (0.0, 1.0, 1e9):
        tuned, info = tune(rule, preds, TuningConfig(select="conservative", tolerance=tol))
        se = info["standard_error"]
        assert se > 0 and info["best_on_tuning_data"]["hm"] == pytest.approx(best)
        band = [s for s, _ in outs if s["hm"] >= best - tol * se - 1e-12]
        got = summary(outcomes(tuned, preds))
        assert got["hm"] >= best - tol * se - 1e-12 and got == info["on_tuning_data"]
        assert got["earliness"] == pytest.approx(max(s["earliness"] for s in band))
    assert tuned.threshold == 1.01 and got["earliness"] == 1.0
    assert tune(rule, preds, TuningConfig(tolerance=0.0))[1]["on_tuning_data"]["hm"] == pytest.approx(best)


def test_cost_alpha_trades_accuracy_for_earliness():
    preds = _train_set()
    early = tune(build("threshold"), preds, TuningConfig(objective="cost", alpha=0.1))[1]["on_tuning_data"]
    late = tune(build("threshold"), preds, TuningConfig(objective="cost", alpha=0.9))[1]["on_tuning_data"]
    assert early["earliness"] < late["earliness"] and early["acc"] <= late["acc"]


def test_teaser_fits_and_tunes_on_training_predictions():
    preds = _train_set(40)
    tuned, info = tune(build("teaser"), preds, TuningConfig())
    assert not tuned.needs_tuning and len(tuned.weights) == 4 and info["on_tuning_data"]["hm"] > 0
    spec = tuned.spec()
    assert build(spec).spec() == spec  # plain JSON round trip (what the checkpoint stores)
    assert build(spec).decide(preds[0].probs) == tuned.decide(preds[0].probs)


def test_temperature_recovers_overconfidence():
    """Labels drawn from softmax(z); the model reports softmax(3 z) (too sharp): T ~ 3 brings it back."""
    rng = np.random.default_rng(1)
    preds = []
    for i in range(60):
        z = rng.normal(scale=1.2, size=(20, 3))
        q = np.exp(z) / np.exp(z).sum(1, keepdims=True)
        y = np.array([rng.choice(3, p=r) for r in q])
        sharp = np.exp(3 * z) / np.exp(3 * z).sum(1, keepdims=True)
        for t in range(20):  # one-frame sequences, each with its own drawn label
            preds.append(seq(sharp[t:t + 1], int(y[t]), f"c{i}_{t}"))
    T = fit_temperature(preds)
    assert 2.3 < T < 3.8
    tuned, info = tune(build("threshold"), preds, TuningConfig(calibration="temperature"))
    assert tuned.temperature == info["temperature"] == T
    assert ece(preds, T) < ece(preds)


def test_tuning_config_rejects_bad_values():
    with pytest.raises(ConfigError, match="k_inner"):
        TuningConfig(k_inner=1)
    with pytest.raises(ConfigError, match="objective"):
        TuningConfig(objective="auc")
    with pytest.raises(ConfigError, match="alpha"):
        TuningConfig(alpha=2)
    with pytest.raises(ConfigError, match="select"):
        TuningConfig(select="latest")
    with pytest.raises(ConfigError, match="tolerance"):
        TuningConfig(tolerance=-1)
