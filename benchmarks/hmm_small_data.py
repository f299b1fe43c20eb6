"""The small-data HMM case: 10 classes x 5 training sequences of 1-channel quantised sensor counts,
lengths 30-360 (``tests/test_degenerate_fits.quantised_set``), held-out set of the same shape (seed 1).

Prints the held-out whole-sequence accuracy of the default ``HMMBaseline`` with the degenerate-fit handling,
and with its health check switched off (``hmm._degenerate`` always healthy: the plain EM fit is kept; the
fewer-states rule still applies), plus the predicted-class
histogram. Run from the repository root: ``python benchmarks/hmm_small_data.py`` (results:
benchmarks/hmm_small_data.md)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from manipred.models.baselines import HMMBaseline  # noqa: E402
from manipred.models.baselines import hmm as hmm_mod  # noqa: E402
from tests.test_degenerate_fits import quantised_set  # noqa: E402


def run(label: str) -> None:
    tr, ytr = quantised_set(0)
    te, yte = quantised_set(1)
    t0 = time.perf_counter()
    model = HMMBaseline().fit(tr, ytr, 10)
    fit_s = time.perf_counter() - t0
    probs = [model.predict_frames(s) for s in te]
    pred = np.array([p[-1].argmax() for p in probs])
    finite = all(np.isfinite(p).all() for p in probs)
    print(f"{label}: acc {np.mean(pred == yte):.2f} (chance 0.10), finite probabilities {finite}, "
          f"predicted classes {np.bincount(pred, minlength=10).tolist()}, fit {fit_s:.1f} s")


if __name__ == "__main__":
    run("with the degenerate-fit handling")
    hmm_mod._degenerate = lambda *a, **k: ""
    run("health check off (plain EM kept)")
