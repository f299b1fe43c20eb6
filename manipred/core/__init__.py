"""Errors, file io, the per-frame contract, the registry, plugins and typed specs: what every layer uses."""
