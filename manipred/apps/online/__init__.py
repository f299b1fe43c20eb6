"""Online (streaming) prediction: ``predictor.OnlinePredictor`` (frame -> actions, forces, decision), the
``manipred stream`` / ``manipred export`` commands (``cli``), the ONNX export and the overlay video."""
