"""The ``manipred`` command: Lightning subcommands (fit/validate/test/predict) through LightningCLI, the rest
(list, validate ROOT, synth, extract, ...) as small jsonargparse commands. Errors print one line, exit 2."""
from __future__ import annotations

import difflib
import os
import sys

# OpenMP's busy-waiting slows torch down when anything else shares the cores; set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# FFmpeg (inside OpenCV) chatters about clips that decode fine; manipred reports unreadable videos itself.
# Set either variable to see FFmpeg/OpenCV logs again.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from manipred.core.errors import ManipredError, user_error

LIGHTNING = ("fit", "validate", "test", "predict")
USAGE = """usage: manipred <command> [options]

commands:
  fit --config CFG         train (then test on the held-out fold, write metrics.json, report.md, plots)
  test --config CFG --ckpt_path CKPT   test a trained checkpoint
  predict --config CFG --ckpt_path CKPT   per-frame predictions of the test fold
  validate --config CFG    Lightning's validation loop
  validate ROOT            check a dataset folder and print every problem found
  list [KIND]              registered components (kinds: backbone tracker encoder head baseline dataset)
  synth --preset P --out DIR [--seed N] [--preview PNG]   generate a synthetic dataset
  import videos|features|ts ... --out ROOT   your own clips, feature files or a .ts pair as a dataset
  extract --config CFG     track, crop and cache backbone features for the config's dataset
  boxes --config CFG       run the config's tracker once, write <root>/boxes-<tracker>/<seq_id>.csv
  crossval --config CFG    fit + test every fold (leave-one-subject-out by default), aggregate, resumable
  report RUN [RUN ...] [--plot PNG]   several runs side by side, as the paper's tables (and figure)
  sweep --config CFG --sweep SWEEP   an Optuna study over dotted config keys (grid, random, tpe), leaderboard
  stream --ckpt CKPT --source VIDEO|camera:N   online prediction frame by frame (JSON lines, overlay video)
  export --ckpt CKPT --out model.onnx          ONNX export of the streaming model
  humanstudy make|serve|score                  the paper's human prediction study
  annotate ROOT [--port N] [--no-browser]      a local page to label clips (touch frame, action, hand boxes)

common options: --plugins PATH (plugin .py file or folder, repeatable), --debug (show tracebacks)
"""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("MANIPRED_DEBUG") == "1"
    if "--debug" in argv:
        argv.remove("--debug")
    try:
        return _dispatch(argv)
    except Exception as e:  # noqa: BLE001 - user errors may arrive wrapped by jsonargparse/Lightning
        user = user_error(e)
        if user is None or debug:
            raise
        print(f"manipred: error: {user}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("manipred: interrupted", file=sys.stderr)
        return 130


def _dispatch(argv: list[str]) -> int:
    from manipred.core import plugins

    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    plugins.load(plugins.paths_in_argv(rest))
    if cmd == "validate" and rest and not rest[0].startswith("-"):
        from manipred.apps.commands import validate_dataset

        return validate_dataset(rest)
    if cmd == "fit":
        from manipred.training.pipeline import fit

        return fit(plugins.without_plugin_options(rest))
    if cmd in LIGHTNING:
        from manipred.training.lightning_cli import run_lightning

        return run_lightning([cmd, *plugins.without_plugin_options(rest)])
    from manipred.apps import commands

    fn = commands.COMMANDS.get(cmd)
    if fn is None:
        known = sorted([*LIGHTNING, *commands.COMMANDS])
        close = difflib.get_close_matches(cmd, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ManipredError(f"unknown command {cmd!r}{hint} (commands: {', '.join(known)})")
    return fn(plugins.without_plugin_options(rest))


if __name__ == "__main__":
    sys.exit(main())
