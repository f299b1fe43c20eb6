"""The LiteRT runtime (package ``ai-edge-litert``, extra ``manipred[hands]``) and the two MediaPipe hand models
shipped in ``manipred/tracking/models/`` (Apache-2.0, see the NOTICE.md there). Nothing is downloaded."""
from __future__ import annotations

from pathlib import Path

from manipred.errors import ConfigError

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
        raise ConfigError(f"{path}: hand model file missing (reinstall manipred; see manipred/tracking/models)")
    if int(threads) < 1:
        raise ConfigError(f"tracker 'mediapipe': threads must be >= 1, got {threads}")
    interp = Interpreter(model_path=str(path), num_threads=int(threads))
    interp.allocate_tensors()
    return interp
