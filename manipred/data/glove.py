"""Force-glove signal processing: volts -> newtons (the paper's formula), mains notch filter, resampling
to video frame times."""
from __future__ import annotations

import numpy as np

LBF_TO_N = 4.448  # the paper's factor: sensor calibration is in pounds-force


def volts_to_newtons(v_out: np.ndarray, v_in: float, c1: float, c2: float) -> np.ndarray:
    """F = 4.448 * (C1 * Vout / (Vin - Vout) - C2), clipped at 0 (a sensor cannot pull)."""
    v_out = np.asarray(v_out, dtype=np.float64)
    if np.any(v_out < 0) or np.any(v_out >= v_in):
        bad = v_out[(v_out < 0) | (v_out >= v_in)][0]
        raise ValueError(f"glove voltage {bad:.4g} V outside [0, Vin={v_in}) V")
    return np.maximum(LBF_TO_N * (c1 * v_out / (v_in - v_out) - c2), 0.0)


def newtons_to_volts(force: np.ndarray, v_in: float, c1: float, c2: float) -> np.ndarray:
    """Inverse of :func:`volts_to_newtons` for forces > 0 (used by the synthetic glove)."""
    r = (np.asarray(force, dtype=np.float64) / LBF_TO_N + c2) / c1
    return v_in * r / (1.0 + r)


def notch(x: np.ndarray, fs: float, mains_hz: float = 50.0, quality: float = 30.0) -> np.ndarray:
    """Zero-phase IIR notch at ``mains_hz`` (and no-op when the sensor rate cannot represent it)."""
    x = np.asarray(x, dtype=np.float64)
    if mains_hz <= 0 or mains_hz >= fs / 2 or x.shape[0] < 16:
        return x
    from scipy import signal  # here, not at the top: scipy.signal costs seconds to import, and only this needs it

    b, a = signal.iirnotch(mains_hz, quality, fs)
    return signal.filtfilt(b, a, x, axis=0, padlen=min(3 * max(len(a), len(b)), x.shape[0] - 1))


def resample_to_frames(times: np.ndarray, values: np.ndarray, n_frames: int, fps: float,
                       offset: float = 0.0) -> np.ndarray:
    """Linear interpolation of a log (``times``: seconds, sensor clock) onto frame times ``offset + i / fps``
    (``offset``: sensor time of frame 0); frames outside the log take the nearest sample."""
    t_frames = offset + np.arange(n_frames) / float(fps)
    return np.stack([np.interp(t_frames, times, values[:, j]) for j in range(values.shape[1])], axis=1)

