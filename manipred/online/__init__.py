"""Online (streaming) prediction: ``OnlinePredictor`` (frame -> actions, forces, stability decision),
``manipred stream`` / ``manipred export`` (see ``manipred.online.cli``), ONNX export and the overlay video."""
from manipred.online.predictor import FramePrediction, OnlinePredictor, StabilityRule

__all__ = ["FramePrediction", "OnlinePredictor", "StabilityRule"]
