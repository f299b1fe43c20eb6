"""Online prediction: ``predictor``, the ``stream``/``export`` commands (``cli``), ONNX ``export``, ``overlay``."""
