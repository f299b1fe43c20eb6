"""Shared fixtures: tiny datasets made in tmp folders (no video needed for feature-only datasets)."""
from __future__ import annotations

import os
from pathlib import Path

import lightning.pytorch  # noqa: F401  (its log handlers must bind the real stderr, not a test capture)
import numpy as np
import pytest

from manipred.data.manifest import write_dataset

REPO = Path(__file__).resolve().parents[1]
# The real 640x480 hand clip (OpenCV sample data, Apache-2.0/BSD-3; see tests/data/NOTICE.md), kept in the
# repository so the tests that decode, track and stream a real video run on any checkout.
BOX_MP4 = REPO / "tests" / "data" / "box.mp4"
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `pytest -n N` (the README's test command): N workers share the cores, so each computes on one thread
    # (its CLI subprocesses too); two threads per worker would oversubscribe the cores and spin
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = "1"
    import torch

    torch.set_num_threads(1)
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MANIPRED_WANDB", "0")  # W&B costs seconds a run; tests that check it turn it back on
os.environ.setdefault("WANDB_SILENT", "true")

# A fixed decision rule (today's untuned one): a fit with it trains no inner tuning models, for tests of
# something else (resuming, sweeping)
PINNED_RULE = {"name": "stable", "k": 5, "threshold": 0.5}

ACTIONS = {"cup": ["drink", "pound", "shake"], "sponge": ["squeeze", "wash", "wipe"]}


def make_feature_dataset(root: Path, subjects: int = 3, reps: int = 3, dim: int = 12, seed: int = 0,
                         forces: bool = True, actions: dict | None = None) -> Path:
    """A features-only dataset: class-dependent drift that appears after the touching point, plus noise."""
    rng = np.random.default_rng(seed)
    actions = actions or ACTIONS
    (root / "features").mkdir(parents=True, exist_ok=True)
    (root / "forces").mkdir(exist_ok=True)
    names = [f"{o}/{a}" for o, acts in actions.items() for a in acts]
    protos = rng.normal(size=(len(names), dim))
    rows = []
    for s in range(subjects):
        style = rng.normal(scale=0.3, size=dim)
        for o, acts in actions.items():
            for a in acts:
                c = names.index(f"{o}/{a}")
                for r in range(reps):
                    T = int(rng.integers(20, 36))
                    touch = int(rng.integers(6, 12))
                    ramp = np.clip((np.arange(T) - touch + 4) / 8.0, 0, 1)[:, None]
                    x = style + ramp * protos[c] + rng.normal(scale=0.5, size=(T, dim))
                    sid = f"s{s}_{o}_{a}_{r}"
                    np.save(root / "features" / f"{sid}.npy", x.astype(np.float32))
                    row = {"seq_id": sid, "subject": f"s{s}", "object": o, "action": a, "n_frames": T,
                           "touch_frame": touch, "fps": 30, "features": f"features/{sid}.npy"}
                    if forces:
                        f = np.clip(ramp * (1 + c % 3) + rng.normal(scale=0.05, size=(T, 4)), 0, None)
                        np.savetxt(root / "forces" / f"{sid}.csv", f, delimiter=",", header="ring,middle,pointer,thumb",
                                   comments="")
                        row["forces"] = f"forces/{sid}.csv"
                    rows.append(row)
    write_dataset(root, {"name": "features-test", "actions": actions,
                         "forces": {"unit": "newton", "fingers": ["ring", "middle", "pointer", "thumb"]}}, rows)
    return root


def vf_configs(tmp_path: Path, data: dict, epochs: int, lstm: dict | None = None,
               action_data: dict | None = None) -> tuple[dict, Path]:
    """(a V+F fit config, its force stage's checkpoint path): a tiny force-LSTM config written to
    ``tmp_path/force.yaml`` (trained into ``tmp_path/force`` by the V+F fit) and the action model that uses it."""
    import yaml

    lstm = lstm or {"name": "lstm", "hidden": 8, "proj": 8}
    module = "manipred.models.module.ManipulationModule"
    force = {"plots": False, "trainer": {"max_epochs": epochs, "default_root_dir": str(tmp_path / "force"), "accelerator": "cpu"},
             "data": data, "model": {"class_path": module,
                                     "init_args": {"encoder": lstm, "heads": {"force": {"name": "force"}}}}}
    (tmp_path / "force.yaml").write_text(yaml.safe_dump(force))
    fckpt = tmp_path / "force" / "model.ckpt"
    cfg = {"plots": False, "trainer": {"max_epochs": epochs, "default_root_dir": str(tmp_path / "run"), "accelerator": "cpu"},
           "data": action_data or data, "model": {"class_path": module, "init_args": {
               "encoder": lstm, "force_stage": {"config": str(tmp_path / "force.yaml"), "ckpt": str(fckpt)}}}}
    return cfg, fckpt


@pytest.fixture
def feature_dataset(tmp_path) -> Path:
    return make_feature_dataset(tmp_path / "feats")


# The files that take longest (``pytest --durations``), collected first: under ``pytest -n 2 --dist loadfile``
# each file runs on one worker, and a long file picked up last would run alone at the end while the other
# worker idles. Only the order changes; every test still runs.
LONGEST_FIRST = ("test_configs.py", "test_sweep.py", "test_lockstep.py", "test_roundtrip.py", "test_resume.py",
                 "test_quickstart.py", "test_cli.py", "test_loggers.py", "test_walkthrough.py", "test_leakage.py",
                 "test_determinism.py", "test_baselines_loop.py", "test_val_accuracy.py", "test_degenerate_fits.py")


def pytest_collection_modifyitems(session, config, items) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keeps its order
