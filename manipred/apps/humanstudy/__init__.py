"""The paper's human study and its C-vs-H comparison: ``make`` a study folder, ``serve`` it, ``score`` it."""
