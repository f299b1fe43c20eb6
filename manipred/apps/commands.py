"""The non-Lightning subcommands (``COMMANDS``). Each parses with jsonargparse, like LightningCLI does, so options
and ``--config`` files behave the same everywhere."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

from manipred.core import registry
from manipred.core.errors import ManipredError
from manipred.training.parsing import parser as _parser


def list_components(argv: list[str]) -> int:
    p = _parser("list", "List registered components with a one-line description each.")
    p.add_argument("kind", nargs="?", default=None, help=f"one of {', '.join(registry.KINDS)} (default: all)")
    p.add_argument("--pattern", default="*", help="glob on the names, e.g. 'timm*'")
    a = p.parse_args(argv)
    for kind in [a.kind] if a.kind else registry.kinds():
        print(f"{kind}:")
        print("\n".join(f"  {n:<20} {registry.describe(kind, n)}" for n in registry.names(kind, a.pattern))
              or "  (none)")
    return 0


def validate_dataset(argv: list[str]) -> int:
    from manipred.data.manifest import Problems, load_dataset

    p = _parser("validate", "Check a dataset folder (dataset.json, manifest.csv and every file it names).")
    p.add_argument("root", help="dataset root folder")
    a = p.parse_args(argv)
    problems = Problems()
    ds = load_dataset(a.root, problems=problems)
    if problems.items:
        print(*problems.items, sep="\n", file=sys.stderr)
        print(f"{a.root}: {len(problems.items)} problem(s) found", file=sys.stderr)
        return 1
    known = sum(r.has_touch for r in ds.records)
    print(f"{a.root}: OK — {len(ds.records)} sequences, {len(ds.class_names)} classes, "
          f"{len({r.subject for r in ds.records})} subjects; touch frame known for {known} of {len(ds.records)}")
    _box_coverage(ds)
    problem = ds.unclassifiable()
    if problem is not None:  # valid data (a force-only model can use it), but not for an action classifier
        print(f"warning: {problem}", file=sys.stderr)
    return 0


def _box_coverage(ds) -> None:
    """One line per box file that misses frames, and one for all of them (``validate ROOT``)."""
    from manipred.data.boxes import coverage
    from manipred.data.manifest import read_boxes

    with_boxes = [r for r in ds.records if r.boxes is not None]
    if not with_boxes:
        return
    have = total = 0
    for r in with_boxes:
        b = read_boxes(r)
        c = coverage(b)
        n = int(round(c * len(b)))
        have, total = have + n, total + len(b)
        if c < 1:
            print(f"{r.boxes}: box file covers {100 * c:.0f} % of frames ({len(b) - n} of {len(b)} without a box)")
    print(f"box files for {len(with_boxes)} of {len(ds.records)} sequences; they cover "
          f"{100 * have / max(total, 1):.0f} % of their frames")


def synth(argv: list[str]) -> int:
    from manipred.data import synth as gen

    p = _parser("synth", "Generate a procedural synthetic dataset (SynthMAD/SynthHAF) in the manipred layout.")
    p.add_argument("--preset", default="quickstart", help=f"one of {', '.join(gen.PRESETS)}")
    p.add_argument("--out", required=True, help="output dataset root")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preview", default=None, help="also write a contact sheet PNG here")
    p.add_argument("--set", type=dict, default={}, help="preset overrides, e.g. --set '{reps: 2, width: 160}'")
    a = p.parse_args(argv)
    root = gen.generate(a.preset, a.out, seed=a.seed, **a.set)
    print(f"wrote {root}")
    if a.preview:
        print(f"wrote {gen.preview(root, a.preview)}")
    return 0


def extract(argv: list[str]) -> int:
    from manipred.core.registry import plain
    from manipred.features.datamodule import SequenceDataModule
    from manipred.training.lightning_cli import parse_config

    if any(a in ("-h", "--help") for a in argv):
        print("usage: manipred extract --config CFG [fit's options]\n\nTrack, crop and cache backbone features for "
              "the dataset of a config's data section (the config is parsed and checked as fit parses it).\n"
              "Runs in Lightning's predict loop on the trainer's --trainer.accelerator, --trainer.devices, "
              "--trainer.num_nodes and --trainer.strategy (e.g. --trainer.devices 2 --trainer.strategy ddp): "
              "each process extracts its share of the sequences into the shared cache; a rerun does only the "
              "missing ones.")
        return 0
    from manipred.features.predict_loop import extract_on_trainer

    cfg = parse_config(["fit", *argv])
    dm = SequenceDataModule(**plain(cfg.data))
    ex = extract_on_trainer(dm.load(), dm.tracker_spec, dm.backbone_spec, dm.crop, dm.cache_dir, dm.cache_dtype,
                            dm.num_workers, trainer=plain(cfg.trainer))
    if ex is None:  # another rank: rank 0 reports
        return 0
    print(f"{len(ex.paths)} feature sequences in {ex.folder} ({ex.computed} computed now, "
          f"{ex.forwards} backbone forwards)")
    known = {k: v for k, v in ex.frames_without_hand().items() if v is not None}
    if known:
        missing = {k: v for k, v in known.items() if v[0] > 0}
        print(f"frames without a hand: {sum(v[0] for v in known.values())} of {sum(v[1] for v in known.values())} "
              f"in {len(missing)} of {len(known)} sequences" + (":" if missing else ""))
        for sid, (n, total) in sorted(missing.items()):
            print(f"  {sid}: {n}/{total}")
    return 0


def report(argv: list[str]) -> int:
    from manipred.core.io import write_text
    from manipred.evaluation.report import compare_runs
    from manipred.evaluation.units import load_run_units

    p = _parser("report", "Put the metrics of several runs (fit or crossval directories) side by side; with two "
                "or more, a Differences table compares each with the first (paired over shared folds, seeds and "
                "sequences: Δ, its 95 % CI, p).")
    p.add_argument("runs", nargs="+", help="run directories (each with metrics.json); NAME=DIR to set a column name")
    p.add_argument("--out", default=None, help="also write the Markdown here")
    p.add_argument("--plot", default=None, help="also write a PNG of accuracy (per object) and entropy over "
                   "touch-aligned time, one line per run")
    a = p.parse_args(argv)
    runs = []
    for spec in a.runs:
        name, _, path = spec.rpartition("=")  # no "=": ("", "", spec)
        mfile = Path(path) / "metrics.json"
        if not mfile.is_file():
            raise ManipredError(f"{mfile}: missing (not a finished run directory)")
        try:
            runs.append((name or Path(path).name, json.loads(mfile.read_text())))
        except json.JSONDecodeError as e:
            raise ManipredError(f"{mfile}: not valid JSON ({e})") from None
    units = [load_run_units(spec.rpartition("=")[2]) for spec in a.runs] if len(runs) > 1 else None
    text = compare_runs(runs, units)
    print(text)
    if a.out:
        write_text(a.out, text)
    if a.plot:
        from manipred.evaluation.plots import plot_compare

        if plot_compare(runs, a.plot) is None:
            raise ManipredError(f"report --plot {a.plot}: no run has action predictions to plot")
    return 0


def _lazy(module: str, attr: str):
    """A subcommand implemented elsewhere, imported only when it runs."""
    def run(argv: list[str]) -> int:
        return getattr(importlib.import_module(module), attr)(argv)
    return run


COMMANDS = {"stream": _lazy("manipred.apps.online.cli", "stream"),
            "export": _lazy("manipred.apps.online.cli", "export"),
            "humanstudy": _lazy("manipred.apps.humanstudy.cli", "main"),
            "sweep": _lazy("manipred.training.sweep", "main"),
            "import": _lazy("manipred.data.importers", "main"),
            "boxes": _lazy("manipred.apps.export_boxes", "main"),
            "annotate": _lazy("manipred.apps.annotate.cli", "main"),
            "crossval": _lazy("manipred.training.crossval", "main"),
            "list": list_components, "synth": synth, "extract": extract, "report": report}
