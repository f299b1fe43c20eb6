"""manipred: online prediction of manipulation actions and finger-tip forces from video of the hand."""
__version__ = "0.1.0"
