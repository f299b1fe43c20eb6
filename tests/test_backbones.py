"""Registered backbones: hog, efficientnet_lite0 (real shipped weights), vgg16, timm. CPU only, no network."""
from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
import torch

from manipred.core import registry
from manipred.features.backbones.efficientnet_lite import (TIMM_NAME, build_efficientnet_lite0, map_lite0_state_dict,
                                                  shipped_weights_path)
from manipred.features.backbones.torch_common import resize_patches
from manipred.core.errors import ConfigError

torch.set_num_threads(min(2, torch.get_num_threads()))
skd = pytest.importorskip("skimage.data")
R18 = {"name": "timm", "model": "resnet18", "input_size": 96}  # small input: fast timm tests


def _cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


def crops(n: int, size: int, seed: int = 0) -> np.ndarray:
    """Real-looking patches: random square crops of skimage photos, resized to size×size."""
    rng = np.random.default_rng(seed)
    ims = [skd.chelsea(), skd.coffee(), skd.astronaut()]
    out = []
    for i in range(n):
        im = ims[i % len(ims)]
        h, w = im.shape[:2]
        s = int(rng.integers(min(h, w) // 3, min(h, w)))
        y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
        out.append(im[y:y + s, x:x + s])
    return resize_patches(out, size)


@pytest.fixture(scope="module")
def effnet():
    return registry.build("backbone", "efficientnet_lite0")


@pytest.fixture(scope="module")
def effnet_bf16():
    return registry.build("backbone", {"name": "efficientnet_lite0", "precision": "bf16"})


# -- efficientnet_lite0: real weights ------------------------------------------------------------------------
@pytest.mark.slow
def test_effnet_real_weights_classify_skimage_images(effnet):
    ims = resize_patches([skd.chelsea(), skd.coffee()], 224)  # squash, bilinear; x/127.5 - 1 inside
    p = torch.softmax(torch.from_numpy(effnet.classifier_logits(ims)), -1).numpy()
    assert p[0].argmax() == 285 and p[0, 285] > 0.5, (p[0].argmax(), p[0, 285])  # Egyptian cat (measured 0.788)
    assert p[1].argmax() == 967 and p[1, 967] > 0.5, (p[1].argmax(), p[1, 967])  # espresso (measured 0.918)
    assert effnet.forwards == 0  # logits do not count as feature forwards


@pytest.mark.slow
def test_effnet_pooled_features_are_classifier_input(effnet):
    ims = crops(3, 224)
    feats = effnet(ims)
    assert feats.shape == (3, 1280) and feats.dtype == np.float32
    fc = effnet.model.classifier
    logits = feats @ fc.weight.detach().numpy().T + fc.bias.detach().numpy()
    np.testing.assert_allclose(logits, effnet.classifier_logits(ims), rtol=1e-3, atol=1e-3)


def test_key_mapping_matches_every_tensor_in_order():
    import timm

    source = torch.load(shipped_weights_path(), map_location="cpu", weights_only=True)
    target = timm.create_model(TIMM_NAME, pretrained=False).state_dict()
    assert len(source) == len(target) == 296
    for (sk, sv), (tk, tv) in zip(source.items(), target.items()):
        assert sv.shape == tv.shape, (sk, tk)
        assert sk.rsplit(".", 1)[-1] == tk.rsplit(".", 1)[-1], (sk, tk)
    mapped = map_lite0_state_dict(source, target)
    assert list(mapped) == list(target)
    assert all(mapped[tk] is sv for tk, sv in zip(target, source.values()))
    # a timm-named state dict in the same order maps onto itself
    assert list(map_lite0_state_dict(target, target)) == list(target)


def test_key_mapping_fails_loudly_on_the_first_mismatch(tmp_path):
    import timm

    target = timm.create_model(TIMM_NAME, pretrained=False).state_dict()
    source = OrderedDict(torch.load(shipped_weights_path(), map_location="cpu", weights_only=True))
    keys = list(source)

    bad = OrderedDict(source)
    bad[keys[6]] = torch.zeros(32, 1, 5, 5)  # _blocks.0._depthwise_conv.weight: 3×3 -> 5×5
    with pytest.raises(ConfigError, match=r"tensor #6 '_blocks\.0\._depthwise_conv\.weight' has shape \(32, 1, 5, 5\)"):
        map_lite0_state_dict(bad, target)

    swapped = OrderedDict((k, source[k]) for k in keys[:1] + [keys[2], keys[1]] + keys[3:])  # bn bias before weight
    with pytest.raises(ConfigError, match=r"tensor #1 '_bn0\.bias' is a 'bias'"):
        map_lite0_state_dict(swapped, target)

    short = OrderedDict((k, source[k]) for k in keys[:-1])
    with pytest.raises(ConfigError, match="has 295 tensors.*expects 296"):
        map_lite0_state_dict(short, target)

    path = tmp_path / "corrupt.pth"
    torch.save(bad, path)
    with pytest.raises(ConfigError, match="corrupt.pth.*tensor #6"):
        registry.build("backbone", {"name": "efficientnet_lite0", "weights_path": str(path)})
    (tmp_path / "garbage.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="cannot be read"):
        build_efficientnet_lite0(weights_path=str(tmp_path / "garbage.pth"))


@pytest.mark.slow
def test_effnet_bf16_close_to_fp32(effnet, effnet_bf16):
    ims = crops(6, 224, seed=1)
    a, b = effnet(ims), effnet_bf16(ims)
    assert b.dtype == np.float32 and b.shape == a.shape
    cos = _cos(a, b)
    assert cos.min() > 0.98, cos  # measured ~0.999 (benchmarks/backbone_precision.md)
    assert effnet_bf16.cache_key() != effnet.cache_key()
    assert effnet_bf16.cache_key()["precision"] == "bf16"


@pytest.mark.slow
def test_effnet_batching_forwards_and_cache_key(effnet):
    ims = crops(5, 224, seed=2)
    before = effnet.forwards
    full = effnet(ims)
    assert effnet.forwards == before + 5
    small = registry.build("backbone", {"name": "efficientnet_lite0", "batch_size": 2})
    np.testing.assert_allclose(small(ims), full, rtol=1e-4, atol=1e-4)
    assert small.forwards == 5
    assert small(np.zeros((0, 224, 224, 3), np.uint8)).shape == (0, 1280)
    assert small.forwards == 5
    key = effnet.cache_key()
    assert key["name"] == "efficientnet_lite0" and key["precision"] == "fp32" and key["input_size"] == 224
    assert key["weights"] == f"efficientnet-lite0-57934424.pth:{shipped_weights_path().stat().st_size}"
    with pytest.raises(ValueError, match="N×224×224×3"):
        effnet(np.zeros((1, 64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        effnet(np.zeros((1, 224, 224, 3), np.float32))


@pytest.mark.slow
def test_effnet_random_init_is_explicit_and_seeded(effnet):
    ims = crops(2, 224, seed=3)
    r0 = registry.build("backbone", {"name": "efficientnet_lite0", "pretrained": False})
    r0b = registry.build("backbone", {"name": "efficientnet_lite0", "pretrained": False, "seed": 0})
    r1 = registry.build("backbone", {"name": "efficientnet_lite0", "pretrained": False, "seed": 1})
    assert r0.cache_key()["weights"] == "random:seed=0" and r1.cache_key()["weights"] == "random:seed=1"
    f0, f0b, f1, fp = r0(ims), r0b(ims), r1(ims), effnet(ims)
    np.testing.assert_array_equal(f0, f0b)
    assert not np.allclose(f0, f1) and not np.allclose(f0, fp)
    with pytest.raises(ConfigError, match="pretrained: false"):
        registry.build("backbone", {"name": "efficientnet_lite0", "pretrained": False, "weights_path": "x.pth"})


# -- vgg16 ---------------------------------------------------------------------------------------------------
def test_vgg16_missing_weights_names_the_expected_path(tmp_path):
    old = torch.hub.get_dir()
    torch.hub.set_dir(str(tmp_path / "hub"))
    try:
        with pytest.raises(ConfigError) as e:
            registry.build("backbone", "vgg16")
    finally:
        torch.hub.set_dir(old)
    msg = str(e.value)
    assert str(tmp_path / "hub" / "checkpoints" / "vgg16-397923af.pth") in msg
    assert "weights_path" in msg and "pretrained: false" in msg and "\n" not in msg
    with pytest.raises(ConfigError, match="does not exist"):
        registry.build("backbone", {"name": "vgg16", "weights_path": str(tmp_path / "nope.pth")})


@pytest.mark.slow
def test_vgg16_random_init_fc7():
    vgg = registry.build("backbone", {"name": "vgg16", "pretrained": False, "batch_size": 1})
    assert vgg.feature_dim == 4096 and vgg.input_size == 224
    assert vgg.cache_key()["weights"] == "random:seed=0" and vgg.cache_key()["name"] == "vgg16"
    f = vgg(crops(2, 224, seed=4))
    assert f.shape == (2, 4096) and f.dtype == np.float32 and vgg.forwards == 2
    assert (f >= 0).all() and (f > 0).any()  # fc7 after ReLU
    assert np.isfinite(f).all()


# -- timm ----------------------------------------------------------------------------------------------------
def test_timm_unknown_model_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown timm model 'resnet5o'.*resnet50"):
        registry.build("backbone", {"name": "timm", "model": "resnet5o"})
    with pytest.raises(ConfigError, match="has no argument"):
        registry.build("backbone", {**R18, "pretrianed": False})


@pytest.mark.slow
def test_timm_random_weights_file_and_cache(tmp_path):
    import timm

    ims = crops(2, 96, seed=5)
    rnd = registry.build("backbone", {**R18, "pretrained": False, "seed": 7})
    f = rnd(ims)
    assert f.shape == (2, 512) and f.dtype == np.float32 and rnd.forwards == 2 and rnd.input_size == 96
    assert rnd.cache_key()["weights"] == "random:seed=7" and rnd.cache_key()["name"] == "timm/resnet18"

    # no local weights: clear error, and no download is attempted
    with pytest.raises(ConfigError, match="no local weights for 'resnet18'.*weights_path"):
        registry.build("backbone", {**R18, "hf_cache_dir": str(tmp_path / "hf")})

    # a full state dict (with classifier) from disk: classifier dropped, same features as the source model
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(7)
        full = timm.create_model("resnet18", pretrained=False)
    path = tmp_path / "resnet18_weights.pth"
    torch.save(full.state_dict(), path)
    loaded = registry.build("backbone", {**R18, "weights_path": str(path)})
    full.reset_classifier(0)
    with torch.inference_mode():
        ref = full.eval()(loaded.preprocess(ims)).numpy()
    assert not np.allclose(ref, f)  # random inits differ (the 1000-way fc consumed RNG), the file decides
    np.testing.assert_allclose(loaded(ims), ref, rtol=1e-4, atol=1e-4)
    assert loaded.cache_key()["weights"] == f"resnet18_weights.pth:{path.stat().st_size}"

    # an existing Hugging Face cache entry is found offline
    from safetensors.torch import save_file

    from manipred.features.backbones.timm_backbone import _pretrained_cfg

    hub_id = _pretrained_cfg("resnet18").hf_hub_id
    repo = tmp_path / "hf" / f"models--{hub_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text("abc123")
    (repo / "snapshots" / "abc123").mkdir(parents=True)
    save_file({k: v.contiguous() for k, v in full.state_dict().items()}, str(repo / "snapshots" / "abc123" / "model.safetensors"))
    cached = registry.build("backbone", {**R18, "hf_cache_dir": str(tmp_path / "hf")})
    np.testing.assert_allclose(cached(ims), ref, rtol=1e-4, atol=1e-4)
    assert cached.cache_key()["weights"].startswith(f"{hub_id}/model.safetensors:")

    # a headless (num_classes=0) state dict loads too
    headless = tmp_path / "headless.pth"
    torch.save(full.state_dict(), headless)  # classifier already reset to Identity: no fc keys
    hl = registry.build("backbone", {**R18, "weights_path": str(headless)})
    np.testing.assert_allclose(hl(ims), ref, rtol=1e-4, atol=1e-4)

    # wrong or partial files fail (timm alone would load them non-strictly when num_classes=0)
    partial = tmp_path / "partial.pth"
    sd = full.state_dict()
    sd.pop("layer4.1.bn2.running_var")
    torch.save(sd, partial)
    for bad in (partial, tmp_path / "wrong.pth"):
        if bad.name == "wrong.pth":
            torch.save({"fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)}, bad)
        with pytest.raises(ConfigError, match=f"cannot load weights .*{bad.name}"):
            registry.build("backbone", {**R18, "weights_path": str(bad)})


# -- hog -----------------------------------------------------------------------------------------------------
def test_hog_default_and_custom_geometry():
    hog = registry.build("backbone", "hog")
    assert hog.input_size == 64 and hog.feature_dim == 1764
    p = crops(4, 64)
    f = hog(p)
    assert f.shape == (4, 1764) and f.dtype == np.float32 and hog.forwards == 4
    assert np.isfinite(f).all() and (f >= 0).all() and f.max() <= 1.0
    import cv2
    ref = cv2.HOGDescriptor((64, 64), (16, 16), (8, 8), (8, 8), 9).compute(cv2.cvtColor(p[0], cv2.COLOR_RGB2GRAY))
    np.testing.assert_allclose(f[0], ref.reshape(-1), rtol=1e-6)
    h2 = registry.build("backbone", {"name": "hog", "input_size": 128, "block": 32, "stride": 16, "cell": 16,
                                     "bins": 12})
    assert h2.feature_dim == 7 * 7 * 4 * 12 and h2(crops(1, 128)).shape == (1, h2.feature_dim)
    assert h2.cache_key() != hog.cache_key()
    with pytest.raises(ConfigError, match="multiple of stride"):
        registry.build("backbone", {"name": "hog", "input_size": 60})
    with pytest.raises(ValueError, match="N×64×64×3"):
        hog(crops(1, 32))


# -- common --------------------------------------------------------------------------------------------------
def test_auto_precision_is_bf16_only_where_the_device_computes_it_natively(monkeypatch):
    """``precision: auto`` resolves at construction (so the cache key says which one ran); bf16 asked for on a
    CPU without native bf16 warns. Broken on purpose: resolving auto to bf16 always fails the second half."""
    from pathlib import Path

    from manipred.features.backbones import torch_common

    flags = Path("/proc/cpuinfo").read_text().split() if Path("/proc/cpuinfo").is_file() else None
    if flags is not None:
        assert torch_common.native_bf16(torch.device("cpu")) == ("amx_bf16" in flags or "avx512_bf16" in flags)
    spec = {**R18, "pretrained": False, "precision": "auto"}
    monkeypatch.setattr(torch_common, "native_bf16", lambda device: True)
    b = registry.build("backbone", spec)
    assert b.precision == b.cache_key()["precision"] == "bf16"
    assert next(b.model.parameters()).dtype == torch.bfloat16
    monkeypatch.setattr(torch_common, "native_bf16", lambda device: False)
    b = registry.build("backbone", spec)
    assert b.precision == b.cache_key()["precision"] == "fp32"
    assert next(b.model.parameters()).dtype == torch.float32
    with pytest.warns(UserWarning, match="without AMX or AVX512-BF16 is emulated"):
        assert registry.build("backbone", {**spec, "precision": "bf16"}).precision == "bf16"


def test_bad_precision_and_device_are_config_errors():
    with pytest.raises(ConfigError, match="argument 'precision': expected one of 'fp32', 'bf16', 'bf16-autocast', 'auto', got 'fp16'"):
        registry.build("backbone", {**R18, "pretrained": False, "precision": "fp16"})
    with pytest.raises(ConfigError, match="batch_size"):
        registry.build("backbone", {**R18, "pretrained": False, "batch_size": 0})
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA device"):
            registry.build("backbone", {**R18, "pretrained": False, "device": "cuda"})
