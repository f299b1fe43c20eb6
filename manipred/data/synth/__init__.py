"""SynthMAD / SynthHAF: a procedural benchmark of hands manipulating objects, with touching points, hand boxes
and finger forces, written in the schema-1 layout of :mod:`manipred.data.manifest`.

Layout written under ``out``::

    dataset.json, manifest.csv           written last, atomically (a dataset is complete or absent)
    synth.json                           the generation settings (resume refuses a different setting)
    videos/<seq_id>.mp4                  mp4v, n_frames frames
    boxes/<seq_id>.csv                   x0,y0,x1,y1 ground-truth hand box per frame (px)
    forces/<seq_id>.csv                  newton presets: ring,middle,pointer,thumb per frame (noise-free truth)
                                         volt presets: time,ring,middle,pointer,thumb raw glove volts at the
                                         sensor's rate (noise + mains hum; sensor clock, see force_offset)
    forces_true/<seq_id>.csv             volt presets only: the noise-free per-frame newtons
                                         (what ``manifest.read_forces`` should recover)

Every clip is rendered from ``numpy.random.default_rng`` seeded by (seed, seq_id) and each subject's style by
(seed, subject), so resuming, parallelism and subsets of subjects/objects do not change a clip.

The public API is re-exported here: ``from manipred import synth; synth.generate("tiny", "data/t")``.
"""
from manipred.data.synth.generate import SynthRun, generate, run
from manipred.data.synth.plan import ClipSpec, plan
from manipred.data.synth.presets import PRESETS, resolve
from manipred.data.synth.preview import preview

__all__ = ["PRESETS", "ClipSpec", "SynthRun", "generate", "plan", "preview", "resolve", "run"]
