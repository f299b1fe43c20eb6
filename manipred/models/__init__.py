"""Sequence models: causal temporal encoders, per-frame heads, the plain network and its Lightning wrapper."""
