"""The paper's psychophysics protocol ("An experimental study with humans") and the C-vs-H comparison:
``make`` builds a study folder from a dataset, ``serve`` serves it, ``score`` scores the responses."""
