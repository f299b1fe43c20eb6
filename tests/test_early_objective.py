"""The earliness-aware objective (``heads.action.objective: prefix_weighted``) and the still-rising warning."""
import numpy as np
import pytest
import torch

from manipred.features.datamodule import Dims
from manipred.core.errors import ConfigError
from manipred.training import lockstep
from manipred.models.curve import still_rising
from manipred.models.heads import ActionHead, prefix_weights
from manipred.models.module import ManipulationModule


def _batch(lengths, T=None, n_classes=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    T = T or max(lengths)
    mask = torch.arange(T)[None] < torch.tensor(lengths)[:, None]
    return {"mask": mask, "target": torch.randint(n_classes, (len(lengths),), generator=g)}, \
        torch.randn(len(lengths), T, n_classes, generator=g)


def test_prefix_weights_by_hand():
    """Length 3 with early 1: raw weights 2, 1.5, 1 (sum 4.5); two sequences: each sums to 1/2."""
    w = prefix_weights(torch.tensor([[True, True, True, False], [True, True, True, True]]), 1.0)
    np.testing.assert_allclose(w[0].numpy(), [2 / 9, 1.5 / 9, 1 / 9, 0], rtol=1e-6)
    np.testing.assert_allclose(w[1].numpy(), np.array([2, 5 / 3, 4 / 3, 1]) / 6 / 2, rtol=1e-6)


def test_prefix_weighted_loss_weighs_every_sequence_alike_and_early_frames_more():
    batch, logits = _batch([2, 10])
    head = ActionHead(4, 3, objective="prefix_weighted", early=0.0)
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 1), batch["target"].repeat_interleave(10),
                                           reduction="none").view(2, 10)
    want = (ce[0, :2].mean() + ce[1].mean()) / 2  # early 0: the mean over sequences of their frame means
    torch.testing.assert_close(head.loss(logits, batch), want)
    plain = ActionHead(4, 3).loss(logits, batch)
    torch.testing.assert_close(plain, ce[batch["mask"]].mean())
    # a wrong first frame costs more under prefix_weighted than a wrong last frame; not so under frame
    early = ActionHead(4, 3, objective="prefix_weighted", early=3.0)
    first, last = logits.clone(), logits.clone()
    first[1, 0] = first[1, 0] + 5 * torch.nn.functional.one_hot((batch["target"][1] + 1) % 3, 3)
    last[1, 9] = last[1, 9] + 5 * torch.nn.functional.one_hot((batch["target"][1] + 1) % 3, 3)
    assert early.loss(first, batch) > early.loss(last, batch) + 0.05


def test_bad_objective_fails_in_one_line():
    with pytest.raises(ConfigError, match="objective must be one of frame, prefix_weighted"):
        ActionHead(4, 3, objective="earliest")
    with pytest.raises(ConfigError, match="early must be a number >= 0"):
        ActionHead(4, 3, objective="prefix_weighted", early=-1)


def test_lockstep_trains_the_prefix_weighted_objective():
    """Lockstep computes each model's loss with its own module (heads included), so the objective needs no
    second implementation there and nothing is refused."""
    m = ManipulationModule(encoder={"name": "gru", "hidden": 8, "proj": 6},
                           heads={"action": {"name": "action", "objective": "prefix_weighted"}})
    m.build(Dims(input_dim=5, class_names=["a", "b"], n_forces=1, fingers=["f"]))
    assert lockstep.why_not(m) is None
    m2 = ManipulationModule(encoder={"name": "gru", "hidden": 8, "proj": 6})
    m2.build(Dims(input_dim=5, class_names=["a", "b"], n_forces=1, fingers=["f"]))
    assert lockstep.why_not(m2) is None


def _curve(acc):
    return [{"train/loss": 1 - a, "train/acc_frame": a} for a in acc]


def test_still_rising_warns_on_a_rising_curve_only():
    rng = np.random.default_rng(0)
    rising = np.linspace(0.5, 0.9, 40) + rng.normal(scale=0.005, size=40)
    msg = still_rising(_curve(rising))
    assert msg and "still rising" in msg and "last 10 of 40 epochs" in msg and "\n" not in msg
    plateau = np.concatenate([np.linspace(0.5, 0.9, 30), np.full(10, 0.9)]) + rng.normal(scale=0.005, size=40)
    assert still_rising(_curve(plateau)) is None
    spike = np.full(40, 0.8)
    spike[-1] = 0.95  # one lucky last epoch is not a trend
    assert still_rising(_curve(spike)) is None
    assert still_rising(_curve(np.linspace(0.1, 0.9, 5))) is None  # too short to judge
    loss_only = [{"train/loss": v} for v in np.linspace(2.0, 1.0, 20)]  # a force-only model
    assert "still falling" in still_rising(loss_only)


def test_fit_prints_the_warning_once(capsys):
    m = ManipulationModule()
    m._curve = _curve(np.linspace(0.5, 0.9, 20))

    class _T:
        is_global_zero = True

    m._trainer = _T()
    m.on_train_end()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: fit: the training curve is still rising")
