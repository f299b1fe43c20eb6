"""The force metrics of ``evaluate``: MAE, RMSE and Pearson r over valid frames, per finger and per action."""
from __future__ import annotations

import numpy as np

from manipred.core.contract import FINGERS
from manipred.core.errors import DataError
from manipred.evaluation.sequences import Seq, group_by, pearson


def force_metrics(preds: list[Seq]) -> dict:
    import torch
    from torchmetrics.functional import mean_absolute_error, mean_squared_error

    fs = [s for s in preds if s.p.forces is not None and s.p.forces_true is not None and s.n_valid]
    if not fs:
        return {}
    M = fs[0].p.forces.shape[1]
    for s in fs:
        if s.p.forces.shape[1] != M or s.p.forces_true.shape[1] != M:
            raise DataError(f"{s.p.seq_id}: forces must all have {M} columns like the first sequence")
    names = list(FINGERS) if M == len(FINGERS) else [f"f{i}" for i in range(M)]
    P = np.vstack([s.p.forces[s.valid] for s in fs])
    Y = np.vstack([s.p.forces_true[s.valid] for s in fs])
    ok = ~(np.isnan(P) | np.isnan(Y))
    pt, yt = torch.as_tensor(P[ok.all(1)]), torch.as_tensor(Y[ok.all(1)])

    def mae(a: np.ndarray, b: np.ndarray) -> float | None:
        m = ~(np.isnan(a) | np.isnan(b))
        if not m.any():
            return None
        return float(mean_absolute_error(torch.as_tensor(a[m]), torch.as_tensor(b[m])))

    per_action = {a: mae(np.vstack([s.p.forces[s.valid] for s in g]), np.vstack([s.p.forces_true[s.valid] for s in g]))
                  for a, g in group_by(fs, "cls").items()}
    cols = [(n, P[ok[:, i], i], Y[ok[:, i], i]) for i, n in enumerate(names)]  # a finger's frames without NaN
    return {
        "force_mae": float(mean_absolute_error(pt, yt)) if pt.numel() else None,
        "force_rmse": float(mean_squared_error(pt, yt, squared=False)) if pt.numel() else None,
        "force_r": pearson(pt.numpy().ravel(), yt.numpy().ravel()),
        "force_mae_per_finger": {n: mae(a, b) for n, a, b in cols},
        "force_rmse_per_finger": {n: float(np.sqrt(np.mean((a - b) ** 2))) if a.size else None for n, a, b in cols},
        "force_r_per_finger": {n: pearson(a, b) for n, a, b in cols},
        "force_mae_per_action": per_action,
        "force_n_sequences": len(fs), "force_n_frames": int(P.shape[0]),
    }
