"""Features: the per-frame feature path (tracker -> crop -> backbone) run over a dataset, and its cache."""
