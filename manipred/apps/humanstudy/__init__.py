"""The paper's psychophysics protocol ("An experimental study with humans") and the C-vs-H comparison.

``make``  builds a study folder from a dataset: training demonstrations per action, balanced test segments that
          end at offsets from the touching point (made from the same tracked hand patches the models see),
          randomised per participant, ``study.json`` + a self-contained static page (``index.html``).
``serve`` serves a study folder on 127.0.0.1 (the page also works from ``file://``).
``score`` accuracy per object/action/offset with Wilson 95% intervals, learning across sets (feedback mode),
          and a model run's accuracy on the same segments side by side (Markdown + PNG).
"""
from manipred.apps.humanstudy.make import make_study
from manipred.apps.humanstudy.score import score_study, wilson

__all__ = ["make_study", "score_study", "wilson"]
