"""The LiteRT runtime (package ``ai-edge-litert``, extra ``manipred[hands]``) and the two MediaPipe hand models
shipped in ``manipred/features/tracking/models/`` (Apache-2.0, see the NOTICE.md there). Nothing is downloaded."""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from pathlib import Path

from manipred.core.errors import ConfigError

MODELS = Path(__file__).resolve().parent / "models"
PALM_MODEL = MODELS / "palm_detection_full.tflite"
LANDMARK_MODEL = MODELS / "hand_landmark_full.tflite"


def load_interpreter(model_path, threads: int = 1):
    """A LiteRT interpreter for ``model_path`` with its tensors allocated (XNNPACK on the CPU)."""
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise ConfigError("tracker 'mediapipe' needs the LiteRT runtime: pip install 'manipred[hands]' "
                          "(package ai-edge-litert)") from None
    path = Path(model_path)
    if not path.is_file():
        raise ConfigError(f"{path}: hand model file missing (reinstall manipred; see manipred/features/tracking/models)")
    if int(threads) < 1:
        raise ConfigError(f"tracker 'mediapipe': threads must be >= 1, got {threads}")
    try:
        interp = Interpreter(model_path=str(path), num_threads=int(threads))
        with _quiet_stderr():  # LiteRT logs "INFO: Created TensorFlow Lite XNNPACK delegate" on the C stderr
            interp.allocate_tensors()
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"{path}: LiteRT cannot load the model ({e})") from None
    return interp


@contextmanager
def _quiet_stderr():
    """File descriptor 2 to /dev/null for the duration (C-level log lines; Python exceptions still propagate)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
