"""The ``manipred`` command: Lightning subcommands (fit/validate/test/predict) through LightningCLI, the rest
(list, validate ROOT, synth, extract, ...) as small jsonargparse commands. Errors print one line, exit 2."""
from __future__ import annotations

import os
import sys
from pathlib import Path

# OpenMP's default busy-waiting makes 2-thread torch runs 3-10x slower when anything else shares the cores
# (measured in benchmarks/stream_latency.md); it must be set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# FFmpeg (inside OpenCV) prints decoder chatter such as "A non-intra slice in an IDR NAL unit" for clips that decode
# fine; manipred reports unreadable videos itself, in one line. Set either variable to see FFmpeg/OpenCV logs again.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from manipred.errors import ManipredError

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
  sweep --config CFG --sweep SWEEP   grid/random search over dotted config keys, leaderboard, resumable
  stream --ckpt CKPT --source VIDEO|camera:N   online prediction frame by frame (JSON lines, overlay video)
  export --ckpt CKPT --out model.onnx          ONNX export of the streaming model
  humanstudy make|serve|score                  the paper's human prediction study
  annotate ROOT [--port N] [--no-browser]      a local page to label clips (touch frame, action, hand boxes)

common options: --plugins PATH (plugin .py file or folder, repeatable), --debug (show tracebacks)
"""


def _pop_flag(argv: list[str], flag: str) -> bool:
    if flag in argv:
        argv.remove(flag)
        return True
    return False


def _plugin_paths(argv: list[str]) -> list[str]:
    """``--plugins X`` / ``--plugins=X`` on the command line, plus ``plugins:`` in any ``--config`` YAML."""
    paths, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--plugins" and i + 1 < len(argv):
            paths.append(argv[i + 1])
            i += 2
            continue
        if a.startswith("--plugins="):
            paths.append(a.split("=", 1)[1])
        if a == "--config" and i + 1 < len(argv):
            paths += _config_plugins(argv[i + 1])
        i += 1
    return paths


def _config_plugins(cfg: str) -> list[str]:
    import yaml

    try:
        data = yaml.safe_load(Path(cfg).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return []  # the real parser reports the problem with the file
    found = data.get("plugins") if isinstance(data, dict) else None
    found = [found] if isinstance(found, str) else list(found or [])
    return [str((Path(cfg).parent / p)) if not Path(p).is_absolute() and not Path(p).exists() else p for p in found]


def _strip_plugins(argv: list[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--plugins":
            skip = True
            continue
        if a.startswith("--plugins="):
            continue
        out.append(a)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = _pop_flag(argv, "--debug") or os.environ.get("MANIPRED_DEBUG") == "1"
    try:
        return _dispatch(argv)
    except Exception as e:  # noqa: BLE001 - user errors may arrive wrapped by jsonargparse/Lightning
        user = _user_error(e)
        if user is None or debug:
            raise
        print(f"manipred: error: {user}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("manipred: interrupted", file=sys.stderr)
        return 130


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    first = lines[0] if lines else type(text).__name__
    if first.endswith(":") and len(lines) > 1:
        first = f"{first} {lines[1]}"
    # jsonargparse nests the real reason under "Errors:" / "- ..." lines: keep the most specific one
    detail = next((ln[2:] for ln in lines[1:] if ln.startswith("- ") and "Expected a <class 'NoneType'>" not in ln), "")
    return f"{first} ({detail})" if detail and detail not in first else first


def _user_error(e: BaseException) -> ManipredError | None:
    """The ManipredError behind ``e`` (itself, or its cause/context chain), if any."""
    import argparse

    seen, chain = set(), []
    while e is not None and id(e) not in seen:
        if isinstance(e, ManipredError):
            return e
        seen.add(id(e))
        chain.append(e)
        e = e.__cause__ or e.__context__
    top = chain[0]
    if isinstance(top, argparse.ArgumentError) or type(top).__name__ == "ArgumentError":
        return ManipredError(_one_line(str(top)) + "; see --help")
    if isinstance(top, OSError) and top.filename:
        return ManipredError(f"{top.filename}: {top.strerror or top}")
    return None


def _dispatch(argv: list[str]) -> int:
    from manipred import plugins

    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    plugins.load(_plugin_paths(rest))
    if cmd == "validate" and rest and not rest[0].startswith("-"):
        from manipred.commands import validate_dataset

        return validate_dataset(rest)
    if cmd in LIGHTNING:
        from manipred.lightning_cli import run_lightning

        return run_lightning([cmd, *_strip_plugins(rest)])
    from manipred import commands

    fn = commands.COMMANDS.get(cmd)
    if fn is None:
        import difflib

        known = sorted([*LIGHTNING, *commands.COMMANDS])
        close = difflib.get_close_matches(cmd, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ManipredError(f"unknown command {cmd!r}{hint} (commands: {', '.join(known)})")
    return fn(_strip_plugins(rest))


if __name__ == "__main__":
    sys.exit(main())
