"""Online (streaming) prediction: ``OnlinePredictor`` (frame -> actions, forces, decision rule),
``manipred stream`` / ``manipred export`` (see ``manipred.apps.online.cli``), ONNX export and the overlay video."""
from manipred.apps.online.predictor import FramePrediction, OnlinePredictor

__all__ = ["FramePrediction", "OnlinePredictor"]
