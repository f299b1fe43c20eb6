"""Data layer: dataset layout and validation, video, glove, feature cache, splits, DataModule."""
