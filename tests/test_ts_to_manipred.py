"""benchmarks/ts_to_manipred.py (the UCR/UEA converter of benchmarks/early_decisions.md): per-block statistics
against hand-computed values, causality of ``--pool`` (a frame never sees a later step), training-only
standardisation, and the option checks."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from tests.conftest import REPO


def _module():
    spec = importlib.util.spec_from_file_location("ts_to_manipred", REPO / "benchmarks" / "ts_to_manipred.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ts2m = _module()


def test_block_stats_hand_computed():
    b = np.array([[1.0, 0.0], [3.0, 0.0], [2.0, 6.0]])  # 3 steps, 2 channels
    got = ts2m.block_stats(b)
    # statistic-major: mean, std, min, max, first, last, slope, absdiff; each for channel 0 then 1
    want = [2.0, 2.0,                       # mean
            np.sqrt(2 / 3), np.sqrt(8.0),   # population std
            1.0, 0.0, 3.0, 6.0,             # min, max
            1.0, 0.0, 2.0, 6.0,             # first, last
            0.5, 3.0,                       # least-squares slope per step: t = -1, 0, 1
            1.5, 3.0]                       # mean |step-to-step change|: (2 + 1) / 2, (0 + 6) / 2
    np.testing.assert_allclose(got, want)
    np.testing.assert_allclose(ts2m.block_stats(b, ("max", "first")), [3.0, 6.0, 1.0, 0.0])


def test_single_step_block_has_zero_slope_and_change():
    got = ts2m.block_stats(np.array([[4.0]]))
    np.testing.assert_allclose(got, [4.0, 0.0, 4.0, 4.0, 4.0, 4.0, 0.0, 0.0])


def test_pool_is_causal_and_keeps_the_trailing_block():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(23, 2))
    z = ts2m.pool(x, 5)
    assert z.shape == (5, 16)  # ceil(23 / 5) frames, 8 statistics × 2 channels
    np.testing.assert_allclose(z[4], ts2m.block_stats(x[20:23]))
    for b in range(5):  # changing every step after block b leaves frames 0..b unchanged
        y = x.copy()
        y[5 * (b + 1):] += rng.normal(scale=10.0, size=y[5 * (b + 1):].shape)
        np.testing.assert_array_equal(ts2m.pool(y, 5)[:b + 1], z[:b + 1])
        if b < 4:
            assert not np.allclose(ts2m.pool(y, 5)[b + 1:], z[b + 1:])


def test_parse_stats_refuses_unknown_or_repeated_names():
    assert ts2m.parse_stats("mean, max") == ("mean", "max")
    for bad in ("mean,median", "mean,mean", ""):
        with pytest.raises(ValueError, match="--stats"):
            ts2m.parse_stats(bad)


def _write(path, rows):
    path.write_text("@problemName Tiny\n@classLabel true a b\n@data\n"
                    + "".join(",".join(f"{v:g}" for v in r) + f":{c}\n" for r, c in rows))
    return path


def test_convert_pools_with_training_statistics_only(tmp_path):
    pytest.importorskip("manipred.data.manifest")
    train = _write(tmp_path / "T_TRAIN.ts", [([0, 2, 4, 6, 8], "a"), ([8, 6, 4, 2, 0], "b")])
    out = []
    for k, scale in enumerate((1.0, 100.0)):  # the test split's values must not change the standardisation
        test = _write(tmp_path / f"T_TEST{k}.ts", [([v * scale for v in (1, 1, 1, 1, 1)], "a")])
        root = ts2m.main([str(train), str(test), str(tmp_path / f"out{k}"), "--pool", "2", "--stats", "mean,last"])
        out.append(np.load(root / "features" / "train0000.npy"))
    np.testing.assert_array_equal(out[0], out[1])
    mean, std = 4.0, np.std([0, 2, 4, 6, 8, 8, 6, 4, 2, 0])
    z = (np.array([0, 2, 4, 6, 8]) - mean) / std
    np.testing.assert_allclose(out[0], [[z[:2].mean(), z[1]], [z[2:4].mean(), z[3]], [z[4], z[4]]], rtol=1e-6)
