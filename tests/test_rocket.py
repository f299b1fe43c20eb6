"""The causal MiniRocket encoder: pooled features against hand-computed values, the bias fitting, checkpoints."""
import itertools
import json

import numpy as np
import pytest
import torch
import yaml

from manipred.apps.cli import main
from manipred.core.contract import load_predictions
from manipred.core.errors import ConfigError
from manipred.data import synth
from manipred.data.manifest import load_dataset
from manipred.models.network import build_with_offers
from manipred.models.rocket import MiniRocketEncoder, quantile_sequence

KERNELS = list(itertools.combinations(range(9), 3))


def reference_outputs(x: np.ndarray, channels: list[list[int]], dilation: int) -> np.ndarray:
    """Causal MiniRocket convolution written out: x T×D, one channel list per kernel -> T×84 (zero left padding)."""
    T = len(x)
    out = np.zeros((T, 84))
    for k, pos in enumerate(KERNELS):
        z = x[:, channels[k]].sum(1)
        w = np.full(9, -1.0)
        w[list(pos)] = 2.0
        for t in range(T):
            for j in range(9):
                s = t - (8 - j) * dilation
                out[t, k] += w[j] * (z[s] if s >= 0 else 0.0)
    return out


def tiny(input_dim=1, dilations=1, biases=1, standardize=False):
    torch.manual_seed(0)
    return MiniRocketEncoder(input_dim, dilations=dilations, biases=biases, standardize=standardize).eval()


def test_pooled_features_of_an_impulse_by_hand():
    """x = 1 at frame 0, else 0; kernel 0 has its weights 2 at taps 0, 1, 2 (frames t-8, t-7, t-6 at dilation
    1): its output is -1 at frames 0..5, 2 at frames 6..8, 0 after; with bias 0 the prefix PPV is
    0 (t <= 5), 1/7, 2/8, 3/9, then 3/10, 3/11."""
    enc = tiny()
    enc.dilation.fill_(1)
    x = torch.zeros(1, 11, 1)
    x[0, 0, 0] = 1.0
    h = enc(x)[0, :, 0]  # feature 0: dilation 0, kernel 0, bias 0
    want = [0, 0, 0, 0, 0, 0, 1 / 7, 2 / 8, 3 / 9, 3 / 10, 3 / 11]
    np.testing.assert_allclose(h.numpy(), want, rtol=0, atol=1e-7)


def test_pooled_features_equal_a_written_out_minirocket():
    """Every kernel, two dilations and three biases per kernel on a 4-channel series: the prefix PPV of the
    written-out convolution (channels summed, weights -1/2, causal zero padding)."""
    torch.manual_seed(1)
    enc = MiniRocketEncoder(4, dilations=2, biases=3, standardize=False).eval()
    enc.dilation.copy_(torch.tensor([1, 3]))
    enc.bias.normal_()
    x = np.random.default_rng(0).normal(size=(30, 4))
    h = enc(torch.from_numpy(x).float()[None])[0].numpy().reshape(30, 2, 84, 3)
    for i, d in enumerate((1, 3)):
        chans = [[c for c in row if c < 4] for row in enc.channels[i * 84:(i + 1) * 84].tolist()]
        c = reference_outputs(x, chans, d)
        pos = c[:, :, None] > enc.bias[i].numpy()[None].astype(np.float64)
        ppv = np.cumsum(pos, 0) / np.arange(1, 31)[:, None, None]
        np.testing.assert_allclose(h[:, i], ppv, rtol=0, atol=1e-6)


def test_channel_combinations_are_minirocket_like():
    enc = tiny(input_dim=20, dilations=4)
    used = [[c for c in row if c < 20] for row in enc.channels.tolist()]
    assert all(1 <= len(u) <= 9 and len(set(u)) == len(u) for u in used)
    assert len({len(u) for u in used}) > 3  # the count per kernel varies (2^U(0, log2 10))
    assert tiny(input_dim=1, dilations=2).channels.eq(0).all()  # univariate: the one channel


def test_bias_fit_takes_quantiles_of_the_training_outputs():
    """One training series: every bias is the quantile of its own (dilation, kernel) output on that series at
    MiniRocket's low-discrepancy quantile, so at the last frame its PPV on that series is about 1 - quantile."""
    enc = MiniRocketEncoder(2, dilations=3, biases=2, standardize=False)
    x = torch.from_numpy(np.random.default_rng(3).normal(size=(100, 2))).float()
    state = torch.get_rng_state()
    enc.fit_data([x])
    assert torch.equal(state, torch.get_rng_state()), "fit_data must not draw from the global RNG"
    assert enc.dilation.tolist() == [1, 3, 12]  # floor(2^linspace(0, log2(99 / 8), 3))
    q = quantile_sequence(3 * 84 * 2).reshape(3, 84, 2)
    c = enc._outputs(x[None])[0].double().numpy()
    for i in range(3):
        for k in (0, 41, 83):
            np.testing.assert_allclose(enc.bias[i, k].numpy(), np.quantile(c[:, i, k], q[i, k]), rtol=1e-5, atol=1e-5)
    last = enc(x[None])[0, -1].numpy()
    assert np.abs(last - (1 - q.reshape(-1))).max() <= 0.02 + 1e-6  # ties at a quantile: within 2 frames of 100


def test_bias_fit_is_deterministic_and_standardises():
    seqs = [torch.randn(n, 3) for n in (20, 35, 50)]
    a, b = tiny(input_dim=3, dilations=4, biases=2, standardize=True), tiny(input_dim=3, dilations=4, biases=2,
                                                                              standardize=True)
    a.fit_data(seqs)
    b.fit_data(seqs)
    assert torch.equal(a.bias, b.bias) and torch.equal(a.feature_mean, b.feature_mean)
    f = torch.cat([a(s[None])[0] for s in seqs]).double()
    varies = f.std(0) > 0
    assert varies.sum() > f.shape[1] // 2
    assert f.mean(0).abs().max() < 1e-4 and (f.std(0, unbiased=False)[varies] - 1).abs().max() < 1e-3


def test_fitted_state_round_trips_through_a_state_dict():
    enc = build_with_offers("encoder", {"name": "minirocket", "dilations": 3}, {"input_dim": 5})
    enc.fit_data([torch.randn(40, 5) for _ in range(3)])
    torch.manual_seed(123)  # another draw of channels and seed: all of it must come from the state dict
    other = build_with_offers("encoder", {"name": "minirocket", "dilations": 3}, {"input_dim": 5})
    other.load_state_dict(enc.state_dict())
    x = torch.randn(2, 25, 5)
    assert torch.equal(enc(x), other(x))


def test_streaming_equals_offline_bit_for_bit_past_the_ring():
    """Longer than the ring (8 * max dilation + 1 frames): the ring wraps; every feature is the same bits, also
    on the training series, whose outputs hit the fitted quantiles exactly."""
    enc = tiny(input_dim=3, dilations=3, biases=3, standardize=True)
    seqs = [torch.randn(30, 3) for _ in range(2)]
    enc.fit_data(seqs)
    x = torch.cat([seqs[0], torch.randn(40, 3)])[None]
    assert x.shape[1] > enc.ring_size()
    state = enc.initial_state(1)
    steps = []
    for t in range(x.shape[1]):
        h, state = enc.step(x[:, t], state)
        steps.append(h)
    assert torch.equal(torch.stack(steps, 1), enc(x))


@pytest.mark.parametrize("bad", [{"dilations": 0}, {"biases": 1.5}, {"max_channels": True}])
def test_bad_sizes_fail_in_one_line(bad):
    with pytest.raises(ConfigError, match="encoder minirocket: " + next(iter(bad))):
        MiniRocketEncoder(3, **bad)


def test_fit_without_frames_fails_in_one_line():
    with pytest.raises(ConfigError, match="no training frames"):
        tiny().fit_data([torch.zeros(0, 1)])


def test_training_cache_gives_the_computed_features_and_follows_the_fit():
    """Training batches read each series' features from the cache: the valid frames equal the computed ones
    in any batch composition and padding; a new fit or loaded weights clear it; copies start empty."""
    import copy

    enc = MiniRocketEncoder(2, dilations=2, biases=2)
    seqs = [torch.randn(n, 2) for n in (9, 15, 20)]
    enc.fit_data(seqs)
    enc.train()

    def batch(order):
        T = max(len(seqs[i]) for i in order) + 3
        x = torch.zeros(len(order), T, 2)
        for r, i in enumerate(order):
            x[r, :len(seqs[i])] = seqs[i]
        return x, torch.tensor([len(seqs[i]) for i in order])

    for order in ([0, 1], [2, 0, 1], [1]):
        x, n = batch(order)
        got, want = enc(x, n), enc._features(x)
        for r, L in enumerate(n.tolist()):
            assert torch.equal(got[r, :L], want[r, :L])
    assert len(enc._cache) == 3
    assert len(copy.deepcopy(enc)._cache) == 0
    enc.fit_data(seqs[:1])
    assert len(enc._cache) == 0
    enc(*batch([0]))
    enc.load_state_dict(enc.state_dict())
    assert len(enc._cache) == 0


@pytest.mark.slow
def test_a_minirocket_config_crossvals_and_streams(tmp_path):
    """A config with ``encoder: {name: minirocket}`` and nothing else changed: ``crossval`` over the tiny synthetic
    video set, then ``manipred stream`` of a held-out clip with its fold's checkpoint gives the fold's offline
    per-frame probabilities."""
    root = synth.generate("tiny", tmp_path / "d", progress=False)
    cfg = {"seed_everything": 0, "plots": False,
           "trainer": {"max_epochs": 1, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": {"dataset": {"name": "manifest", "root": str(root)}, "tracker": "camshift", "backbone": "hog",
                    "cache_dir": str(tmp_path / "cache")},
           "decision": {"name": "stable", "k": 5, "threshold": 0.5},
           "model": {"class_path": "manipred.models.module.ManipulationModule",
                     "init_args": {"encoder": {"name": "minirocket", "dilations": 2, "biases": 2}}}}
    (tmp_path / "cv.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "cv"
    assert main(["crossval", "--config", str(tmp_path / "cv.yaml"), "--out", str(out)]) == 0
    folds = json.loads((out / "metrics.json").read_text())["folds"]
    assert len(folds) >= 2 and all(0 <= f["acc_video"] <= 1 for f in folds.values())
    fold = sorted((out / "folds").iterdir())[0]
    off = load_predictions(fold / "predictions.npz")[0]
    rec = {r.seq_id: r for r in load_dataset(root).records}[off.seq_id]
    jl = tmp_path / "s.jsonl"
    assert main(["stream", "--ckpt", str(fold / "model.ckpt"), "--source", str(rec.video), "--jsonl", str(jl),
                 "--object", rec.object, "--boxes", str(rec.boxes)]) == 0
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    probs = np.array([[x["probabilities"][c] for c in off.class_names] for x in lines])
    np.testing.assert_allclose(probs, off.probs, atol=1e-5, rtol=0)
