"""The headline metrics of ``evaluate`` split into per-sequence parts, grouped into (fold, seed) units.

Each headline metric is ``reduce(metric, parts)`` of per-sequence rows, so that resampling or swapping rows
(``stats`` / ``paired``) recomputes it exactly as the evaluator would. A unit's value is the evaluator's value
on its predictions; a run's value is the mean over its units (as ``aggregate`` averages folds).
"""
from __future__ import annotations

import json
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manipred.core.contract import DONE, SequencePrediction, load_predictions, seed_dir
from manipred.core.errors import DataError
from manipred.decision import build
from manipred.decision.outcomes import outcomes
from manipred.evaluation.classification import observed_row, video_correct
from manipred.evaluation.metrics import EvalConfig
from manipred.evaluation.sequences import Seq, mean_of

HEADLINE = ("acc_frame", "acc_video", "hm", "earliness", "auc_observed", "force_mae")
Unit = tuple[str, int]  # (fold, seed)


@dataclass
class UnitScores:
    """One (fold, seed) unit: per metric, the sequence ids of its rows and the per-row parts."""

    ids: dict[str, np.ndarray] = field(default_factory=dict)
    parts: dict[str, tuple[np.ndarray, ...]] = field(default_factory=dict)

    def n(self, metric: str) -> int:
        return len(self.ids.get(metric, ()))

    def take(self, metric: str, ids: list[str]) -> tuple[np.ndarray, ...]:
        where = {s: i for i, s in enumerate(self.ids[metric])}
        rows = np.array([where[s] for s in ids], int)
        return tuple(p[rows] for p in self.parts[metric])


def reduce(metric: str, parts: tuple[np.ndarray, ...]) -> np.ndarray | float:
    """The metric over the row axis: parts shaped (..., n) (``auc_observed``: (..., n, P)); NaN when not
    computable (no rows, no valid value)."""
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        if parts[0].shape[-1 if metric != "auc_observed" else -2] == 0:
            return np.full(parts[0].shape[:-1 if metric != "auc_observed" else -2], np.nan)[()]
        if metric in ("acc_frame", "acc_video", "earliness"):
            return parts[0].mean(-1)
        if metric == "hm":
            a, b = parts[0].mean(-1), 1.0 - parts[1].mean(-1)
            return np.where(a + b == 0, 0.0, 2 * a * b / (a + b))[()]
        if metric == "auc_observed":
            m = np.nanmean(parts[0], -2)
            if m.ndim == 1:  # the evaluator's order of operations: keep the computable fractions, then mean
                m = m[~np.isnan(m)]
                return m.mean() if m.size else np.nan
            return np.nanmean(m, -1)
        if metric == "force_mae":
            c = parts[1].sum(-1)
            return np.where(c > 0, parts[0].sum(-1) / np.maximum(c, 1), np.nan)[()]
    raise ValueError(f"unknown headline metric {metric!r}")


def unit_scores(preds: list[SequencePrediction], cfg=None, rule=None) -> UnitScores:
    """The per-sequence parts of ``preds`` under the evaluator settings ``cfg`` and decision ``rule`` (default:
    the evaluator's stable rule of ``cfg``)."""
    cfg = cfg or EvalConfig()
    rule = cfg.rule(rule)
    seqs = [Seq(p) for p in preds]
    nonempty = [s for s in seqs if s.n_valid > 0]
    lab = [s for s in nonempty if s.labelled]
    u = UnitScores()
    ids = np.array([s.p.seq_id for s in lab], dtype=object)
    frame = np.array([float(s.correct[s.valid].mean()) for s in lab])
    video = np.array([float(video_correct(s)) for s in lab])
    outs = outcomes(rule, [s.p for s in lab])
    correct = np.array([float(o.correct) for o in outs])
    early = np.array([o.earliness for o in outs], dtype=np.float64)
    obs = np.array([observed_row(s, cfg.observed_points) for s in lab]).reshape(len(lab), cfg.observed_points)
    for m, parts in (("acc_frame", (frame,)), ("acc_video", (video,)), ("earliness", (early,)),
                     ("hm", (correct, early)), ("auc_observed", (obs,))):
        u.ids[m], u.parts[m] = ids, parts
    fs = [s for s in nonempty if s.p.forces is not None and s.p.forces_true is not None]
    if fs:
        err, cnt = [], []
        for s in fs:
            P, Y = s.p.forces[s.valid], s.p.forces_true[s.valid]
            ok = ~(np.isnan(P) | np.isnan(Y)).any(1)  # the evaluator drops a frame with any NaN value
            err.append(float(np.abs(P[ok] - Y[ok]).sum()))
            cnt.append(float(ok.sum() * P.shape[1]))
        u.ids["force_mae"] = np.array([s.p.seq_id for s in fs], dtype=object)
        u.parts["force_mae"] = (np.array(err), np.array(cnt))
    return u


def run_value(units: dict[Unit, UnitScores], metric: str) -> float | None:
    """The mean over units of the units' values (units where it cannot be computed are skipped)."""
    return mean_of(float(reduce(metric, u.parts[metric])) for u in units.values() if metric in u.parts)


def split_units(preds: list[SequencePrediction], fold: str = "") -> dict[Unit, list[SequencePrediction]]:
    """Predictions grouped by (meta ``fold``, meta ``seed``); ``fold`` and seed 0 where the meta has none."""
    out: dict[Unit, list[SequencePrediction]] = {}
    for p in preds:
        meta = p.meta or {}
        try:
            key = (str(meta.get("fold", fold)), int(meta.get("seed", 0)))
        except (TypeError, ValueError):
            raise DataError(f"sequence {p.seq_id}: meta 'seed' {meta.get('seed')!r} is not an integer") from None
        out.setdefault(key, []).append(p)
    return out


def settings_of(metrics: dict):
    """(EvalConfig, decision rule) that produced ``metrics`` (its ``config`` block and ``decision.rule``; None,
    the evaluator's default, where there is none)."""
    def whole(v):  # an aggregate over folds holds the integer settings as floats
        if isinstance(v, list):
            return [whole(x) for x in v]
        return int(v) if isinstance(v, float) and v.is_integer() else v

    try:
        cfg = EvalConfig(**{k: whole(v) for k, v in (metrics.get("config") or {}).items()})
    except TypeError as e:
        raise DataError(f"metrics 'config': not the evaluator's settings ({e})") from None
    spec = (metrics.get("decision") or {}).get("rule")
    if not isinstance(spec, dict) or not spec.get("name"):  # folds with different rules average to no rule
        return cfg, None
    return cfg, build({k: whole(v) for k, v in spec.items()})


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: not readable JSON ({e})") from None


def _unit_dirs(run_dir: Path) -> list[tuple[str, Path]]:
    """(fold name, directory) of every run that holds its own decision rule: the seeds of ``--seeds`` (of each
    crossval fold, or of a fit), else each crossval fold, else the run itself. The levels above hold means
    over them, whose averaged rule decided nothing."""
    def finished(d: Path) -> bool:
        return (d / "predictions.npz").is_file() and (d / "metrics.json").is_file()

    def runs(d: Path, name: str) -> list[tuple[str, Path]]:
        seeds = [s for s in sorted(d.glob(str(seed_dir("", "*")))) if finished(s)]
        return [(name, s) for s in seeds] or ([(name, d)] if finished(d) else [])

    out = []
    for d in sorted(d for d in (run_dir / "folds").glob("*") if d.is_dir()):
        done = next((f for f in (d / DONE, *sorted(d.glob(str(seed_dir("", "*") / DONE)))) if f.is_file()), None)
        out += runs(d, str(_read_json(done).get("fold", d.name)) if done else d.name)
    return out or runs(run_dir, "")


def load_run_units(run_dir: str | Path) -> dict[Unit, UnitScores] | None:
    """The (fold, seed) units of a finished run directory, each scored with its own decision rule (see
    ``_unit_dirs``). None when it has no predictions."""
    sources = _unit_dirs(Path(run_dir))
    if not sources:
        return None
    units: dict[Unit, UnitScores] = {}
    for name, d in sources:
        cfg, rule = settings_of(_read_json(d / "metrics.json"))
        try:
            preds = load_predictions(d / "predictions.npz")
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise DataError(f"{d / 'predictions.npz'}: not a manipred predictions file ({e})") from None
        for key, group in split_units(preds, name).items():
            if key in units:
                raise DataError(f"{Path(run_dir)}: unit (fold {key[0]!r}, seed {key[1]}) appears in two fold folders")
            units[key] = unit_scores(group, cfg, rule)
    return units
