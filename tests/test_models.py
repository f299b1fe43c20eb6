"""Conformance suite: every registered encoder and head (plugins included) gets the same checks."""
import pytest
import torch

from manipred.core import plugins
from manipred.core import registry
from manipred.models.network import ManipulationNet, build_with_offers
from tests.conftest import REPO

plugins.load_path(REPO / "plugins")
ENCODERS = registry.names("encoder")
HEADS = registry.names("head")


@pytest.mark.parametrize("name", ENCODERS)
def test_encoder_shapes_causality_and_streaming(name):
    torch.manual_seed(0)
    enc = build_with_offers("encoder", name, {"input_dim": 8}).eval()
    x = torch.randn(2, 15, 8)
    h = enc(x)
    assert h.shape == (2, 15, enc.out_dim)
    x2 = x.clone()
    x2[:, 9:] = torch.randn(2, 6, 8) * 10  # perturb the future
    h2 = enc(x2)
    assert torch.allclose(h[:, :9], h2[:, :9], atol=1e-5), "output at t must not depend on frames > t"
    assert not torch.allclose(h[:, 9:], h2[:, 9:])
    state = enc.initial_state(2)
    steps = []
    for t in range(15):
        ht, state = enc.step(x[:, t], state)
        steps.append(ht)
    assert torch.allclose(torch.stack(steps, 1), h, atol=1e-5), "step-by-step must equal the full pass"


@pytest.mark.parametrize("name", ENCODERS)
def test_encoder_fit_data_then_streaming_equals_offline(name):
    """The declared fit-from-training-data step (a no-op for trained encoders) runs on variable-length series,
    leaves the global RNG alone, and streaming still equals the offline pass and stays causal."""
    torch.manual_seed(0)
    enc = build_with_offers("encoder", name, {"input_dim": 4}).eval()
    seqs = [torch.randn(n, 4) * 3 + 1 for n in (12, 20, 31)]
    rng = torch.get_rng_state()
    enc.fit_data(seqs)
    assert torch.equal(rng, torch.get_rng_state())
    x = torch.randn(2, 26, 4) * 3 + 1
    h = enc(x)
    x2 = x.clone()
    x2[:, 13:] = -x2[:, 13:]
    assert torch.allclose(enc(x2)[:, :13], h[:, :13], atol=1e-5)
    state, steps = enc.initial_state(2), []
    for t in range(26):
        ht, state = enc.step(x[:, t], state)
        steps.append(ht)
    assert torch.allclose(torch.stack(steps, 1), h, atol=1e-5)


@pytest.mark.parametrize("name", HEADS)
def test_head_fit_step_reduces_loss(name):
    torch.manual_seed(0)
    net = ManipulationNet(6, 3, 4, "lstm", {name: name})
    B, T = 4, 10
    batch = {"features": torch.randn(B, T, 6), "mask": torch.ones(B, T, dtype=torch.bool),
             "lengths": torch.full((B,), T), "target": torch.tensor([0, 1, 2, 0]),
             "class_mask": torch.ones(B, 3, dtype=torch.bool), "forces": torch.rand(B, T, 4),
             "has_forces": torch.ones(B, dtype=torch.bool)}
    batch["mask"][0, 7:] = False
    head = net.heads[name]
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    losses = []
    for _ in range(30):
        out = net(batch["features"], batch["class_mask"])
        loss = head.loss(out[name], batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


def test_action_head_class_mask_gives_zero_probability():
    net = ManipulationNet(6, 4, 4, "lstm", {"action": "action"})
    cm = torch.tensor([[True, True, False, False]])
    p = torch.softmax(net(torch.randn(1, 5, 6), cm)["action"], -1)
    assert torch.all(p[..., 2:] == 0) and torch.allclose(p.sum(-1), torch.ones(1, 5))


# Arguments that make a backbone cheap and offline for the conformance test; a plugin backbone can give its
# own with a ``conformance_args`` class attribute (dict).
BACKBONE_ARGS = {"timm": {"model": "resnet10t", "pretrained": False}, "vgg16": {"pretrained": False},
                 "efficientnet_lite0": {"pretrained": False}}


@pytest.mark.parametrize("name", registry.names("backbone"))
def test_backbone_conformance(name):
    import numpy as np

    factory = registry.entry("backbone", name).factory
    args = {**BACKBONE_ARGS.get(name, {}), **getattr(factory, "conformance_args", {})}
    bb = registry.build("backbone", {"name": name, **args})
    rng = np.random.default_rng(0)
    patches = rng.integers(0, 255, size=(3, bb.input_size, bb.input_size, 3), dtype=np.uint8)
    before = bb.forwards
    feats = bb(patches)
    assert feats.shape == (3, bb.feature_dim) and feats.dtype == np.float32 and np.isfinite(feats).all()
    assert bb.forwards - before == 3
    again = bb(patches[:1])
    assert np.allclose(again[0], feats[0], rtol=1e-4, atol=1e-4), "a patch's features must not depend on its batch"
    key = bb.cache_key()
    assert isinstance(key, dict) and key.get("name")


@pytest.mark.parametrize("name", registry.names("tracker"))
def test_tracker_conformance(name):
    import numpy as np

    tr = registry.build("tracker", name)
    frame = np.full((120, 160, 3), 90, np.uint8)
    frame[40:80, 60:100] = (120, 150, 210)  # a skin-ish patch
    hint = np.array([60, 40, 100, 80], float)
    tr.reset()
    box = np.asarray(tr.step(frame, hint), float)
    assert box.shape == (4,) and box[2] > box[0] and box[3] > box[1]
    assert isinstance(tr.cache_key(), dict)
