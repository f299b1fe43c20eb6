"""Backbones: hand patch (RGB uint8) -> feature vector."""
