"""SynthMAD / SynthHAF: a procedural benchmark of hands manipulating objects, with touching points, hand boxes
and finger forces, in the layout of :mod:`manipred.data.manifest` (files and choices: docs/SYNTH.md). Each clip
is seeded by (seed, seq_id) and each subject's style by (seed, subject), so resuming, parallelism and subsets do
not change a clip. Use: ``from manipred.data import synth; synth.generate("tiny", "data/t")``.
"""
from manipred.data.synth.generate import SynthRun, generate, run
from manipred.data.synth.plan import ClipSpec, plan
from manipred.data.synth.presets import PRESETS, resolve
from manipred.data.synth.preview import preview

__all__ = ["PRESETS", "ClipSpec", "SynthRun", "generate", "plan", "preview", "resolve", "run"]
