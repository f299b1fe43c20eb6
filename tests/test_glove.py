"""Glove processing against numbers computed by hand, not through the code's own inverse."""
import numpy as np
import pytest

from manipred.data import glove


def test_volts_to_newtons_hand_computed():
    """Vout 1 V, Vin 5 V, C1 1.6, C2 0.05: 1.6·1/(5−1) − 0.05 = 0.35 lbf, × 4.448 = 1.5568 N.
    Vout 2.5 V: 1.6·2.5/2.5 − 0.05 = 1.55 lbf = 6.8944 N. Broken once by dropping the −C2 term: 1.7792 N."""
    f = glove.volts_to_newtons(np.array([1.0, 2.5]), v_in=5.0, c1=1.6, c2=0.05)
    np.testing.assert_allclose(f, [1.5568, 6.8944], rtol=0, atol=1e-12)


def test_clipped_at_zero_and_vout_at_or_above_vin_is_an_error():
    """Below Vout = C2·Vin/(C1+C2) = 0.1515 V the formula is negative: a sensor cannot pull, so 0 N.
    Broken once by removing np.maximum(…, 0): −0.2224 N at 0 V."""
    f = glove.volts_to_newtons(np.array([0.0, 0.1, 0.15]), v_in=5.0, c1=1.6, c2=0.05)
    np.testing.assert_array_equal(f, [0.0, 0.0, 0.0])
    assert glove.volts_to_newtons(np.array([0.16]), 5.0, 1.6, 0.05)[0] > 0
    for bad in (5.0, 6.0, -0.1):
        with pytest.raises(ValueError, match="outside"):
            glove.volts_to_newtons(np.array([1.0, bad]), v_in=5.0, c1=1.6, c2=0.05)


def _gain(freq, fs, mains_hz, seconds=30.0):
    """Measured |H(freq)| of ``glove.notch`` at sensor rate ``fs``: amplitude of a unit sinusoid after the
    filter, by projection on sin/cos over the middle half (away from the edge transients)."""
    t = np.arange(int(seconds * fs)) / fs
    y = glove.notch(np.sin(2 * np.pi * freq * t)[:, None], fs, mains_hz)[:, 0]
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    s, c = np.sin(2 * np.pi * freq * t[mid]), np.cos(2 * np.pi * freq * t[mid])
    return float(np.hypot(2 * np.mean(y[mid] * s), 2 * np.mean(y[mid] * c)))


@pytest.mark.parametrize("fs,mains", [(240.0, 50.0), (240.0, 60.0), (1000.0, 50.0)])
def test_notch_response_at_the_sensor_rate(fs, mains):
    """|H(mains)| < 0.01 and |H(5 Hz)| > 0.99 (forces live well below the hum). Broken once by making
    notch() return its input: |H(mains)| = 1.0."""
    assert _gain(mains, fs, mains) < 0.01
    assert _gain(5.0, fs, mains) > 0.99
    assert _gain(2 * mains / 3, fs, mains) > 0.9  # a notch, not a low-pass
