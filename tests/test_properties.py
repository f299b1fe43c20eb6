"""Property tests (hypothesis) for the pieces every metric rests on: splits, touch-aligned indices, the
evaluator's invariances and the decision rule. Small example counts keep the file to a few seconds."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipred.core.contract import SequencePrediction
from manipred.data.manifest import SequenceRecord
from manipred.data.splits import folds
from manipred.core.errors import ConfigError
from manipred.evaluation.metrics import evaluate
from manipred.evaluation.scores import aligned_indices, decision_frame

FAST = settings(max_examples=40, deadline=None)


def _records(draw_subjects, classes, seed):
    rng = np.random.default_rng(seed)
    out = []
    for i, s in enumerate(draw_subjects):
        a = classes[int(rng.integers(len(classes)))]
        out.append(SequenceRecord(f"q{i}", f"s{s}", "cup", a, 10, 3))
    return out


@FAST
@given(subjects=st.lists(st.integers(0, 4), min_size=2, max_size=40), seed=st.integers(0, 2**16))
def test_loso_folds_are_a_partition_with_disjoint_subjects(subjects, seed):
    """Every sequence is tested in exactly one fold, train and test are complements, and no subject is on
    both sides. Broken once by building each loso fold's train set from every sequence (dropping
    ``if records[i].subject != s``): the held-out subject appeared on both sides."""
    recs = _records(subjects, ["a", "b"], seed)
    if len({r.subject for r in recs}) < 2:
        return
    fs = folds(recs, "loso")
    tested = sorted(i for f in fs for i in f.test)
    assert tested == list(range(len(recs)))
    for f in fs:
        assert sorted(f.train + f.test) == list(range(len(recs)))
        assert not {recs[i].subject for i in f.train} & {recs[i].subject for i in f.test}


@FAST
@given(n=st.integers(10, 60), seed=st.integers(0, 2**16), k=st.integers(2, 4),
       scheme=st.sampled_from(["kfold", "kfold_sequences"]))
def test_kfold_folds_are_a_partition(n, seed, k, scheme):
    recs = _records(list(range(n)), ["a", "b"], seed)
    if min(sum(r.action == c for r in recs) for c in "ab") < k:
        return
    fs = folds(recs, scheme, k=k, seed=seed)
    assert len(fs) == k
    assert sorted(i for f in fs for i in f.test) == list(range(n))
    for f in fs:
        assert not set(f.train) & set(f.test) and len(f.train) + len(f.test) == n


@FAST
@given(subjects=st.lists(st.integers(0, 7), min_size=4, max_size=60), seed=st.integers(0, 2**16),
       k=st.integers(2, 4))
def test_kfold_is_grouped_by_subject(subjects, seed, k):
    """``split: kfold`` keeps each subject on one side of every fold (and still tests every sequence once);
    fewer subjects than folds is a one-line error. Broken once by giving the splitter one group per sequence
    (what the old per-sequence k-fold did): hypothesis found subject s0 on both sides (subjects [0, 0, 0, 1],
    k=2)."""
    recs = _records(subjects, ["a", "b"], seed)
    n_subjects = len({r.subject for r in recs})
    if n_subjects < k:
        with pytest.raises(ConfigError, match=f"needs? at least {k} subjects"):
            folds(recs, "kfold", k=k, seed=seed)
        return
    fs = folds(recs, "kfold", k=k, seed=seed)
    assert sorted(i for f in fs for i in f.test) == list(range(len(recs)))
    for f in fs:
        assert f.test and not {recs[i].subject for i in f.train} & {recs[i].subject for i in f.test}


@FAST
@given(T=st.integers(1, 400), data=st.data(), nb=st.integers(1, 50), na=st.integers(2, 80))
def test_aligned_indices_are_monotone_and_in_range(T, data, nb, na):
    """Before contact: non-decreasing, in [0, touch) (or -1 when touch is 0); from contact: non-decreasing,
    starting at the touch frame and ending at the last frame. Broken once by rounding the after part with
    ``+ 1.0`` in place of ``+ 0.5``: it ran past T-1."""
    touch = data.draw(st.integers(0, T - 1))
    idx = aligned_indices(T, touch, nb, na)
    before, after = idx[:nb], idx[nb:]
    assert len(idx) == nb + na
    if touch == 0:
        assert (before == -1).all()
    else:
        assert (np.diff(before) >= 0).all() and before.min() >= 0 and before.max() < touch
    assert (np.diff(after) >= 0).all() and after[0] == touch and after[-1] == T - 1 and after.max() <= T - 1


def _preds(seed, n, C):
    rng = np.random.default_rng(seed)
    names = [f"cup/a{c}" for c in range(C)]
    out = []
    for i in range(n):
        T = int(rng.integers(3, 30))
        probs = rng.dirichlet(np.ones(C) * 0.7, size=T)
        forces = rng.random((T, 2))
        out.append(SequencePrediction(f"v{i}", probs, int(rng.integers(C)), names, int(rng.integers(T)),
                                      forces=forces, forces_true=np.clip(forces + rng.normal(0, .1, (T, 2)), 0, 1),
                                      meta={"subject": "s0", "object": "cup", "action": names[0][4:]}))
    return out


SCALARS = ("acc_frame", "acc_frame_pooled", "acc_video", "acc_video_macro", "chance", "earliness", "auc_observed",
           "hm", "force_mae", "force_rmse")


def _scalars(m):
    return {k: m.get(k) for k in SCALARS}


@FAST
@given(seed=st.integers(0, 2**16), n=st.integers(2, 6), C=st.integers(2, 4), data=st.data())
def test_evaluate_ignores_sequence_order_and_a_consistent_class_permutation(seed, n, C, data):
    """Shuffling the sequences, or renaming classes by a permutation applied to the probabilities' columns,
    class names and targets together, leaves every summary metric unchanged. Broken once by averaging
    acc_frame over the first half of the list only (order changed it), and once by taking the per-frame
    argmax over all columns but the last (``probs[:, :-1]``: the permutation changed it)."""
    preds = _preds(seed, n, C)
    base = _scalars(evaluate(preds))
    order = data.draw(st.permutations(range(n)))
    assert _scalars(evaluate([preds[i] for i in order])) == pytest.approx(base, rel=1e-12, abs=1e-12)
    perm = list(data.draw(st.permutations(range(C))))  # new column j holds old class perm[j]
    inv = {old: new for new, old in enumerate(perm)}
    names = [preds[0].class_names[p] for p in perm]
    moved = [SequencePrediction(p.seq_id, p.probs[:, perm], inv[p.target], names, p.touch_frame, p.mask,
                                p.forces, p.forces_true, p.meta) for p in preds]
    assert _scalars(evaluate(moved)) == pytest.approx(base, rel=1e-12, abs=1e-12)


# The decision rule: today ``decision_frame(probs, k, tau)`` (the stability rule). Another change replaces
# it with registered decision rules; re-point RULE (a function probs -> frame or None, given its two
# parameters) and the monotone parameters below at the new rule and keep the property.
def RULE(probs, k, tau):
    return decision_frame(probs, k, tau)


def _at(frame):
    return np.inf if frame is None else frame


@FAST
@given(seed=st.integers(0, 2**16), T=st.integers(1, 40), C=st.integers(2, 4), k1=st.integers(1, 8),
       dk=st.integers(0, 5), tau1=st.floats(0, 1), dtau=st.floats(0, 1))
def test_decision_rule_is_monotone_in_its_parameters(seed, T, C, k1, dk, tau1, dtau):
    """A stricter rule (longer streak k, higher threshold tau) never decides earlier, and when it decides the
    looser one has decided too. Broken once by inverting the threshold test (``probs[t, lab] <= tau``): a
    higher tau then decided earlier on some sequences."""
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(C) * 0.5, size=T)
    tau2 = min(1.0, tau1 + dtau)
    loose, strict_k, strict_tau = RULE(probs, k1, tau1), RULE(probs, k1 + dk, tau1), RULE(probs, k1, tau2)
    assert _at(loose) <= _at(strict_k) and _at(loose) <= _at(strict_tau)
