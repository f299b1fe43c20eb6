"""The jsonargparse parsers the subcommands share (so options and ``--config`` files behave the same everywhere)."""
from __future__ import annotations

from jsonargparse import ActionConfigFile, ArgumentParser


def parser(prog: str, description: str) -> ArgumentParser:
    return ArgumentParser(prog=f"manipred {prog}", description=description, exit_on_error=False)


def config_parser(prog: str, description: str) -> ArgumentParser:
    """A parser for a full fit config where only the ``data`` section matters (the rest is passed through)."""
    from manipred.features.datamodule import SequenceDataModule

    p = parser(prog, description)
    p.add_argument("--config", action=ActionConfigFile)
    p.add_class_arguments(SequenceDataModule, "data")
    for other in ("trainer", "model", "eval", "decision", "tuning", "ckpt_path", "optimizer", "lr_scheduler", "seed_everything"):
        p.add_argument(f"--{other}", type=object, default=None, help="(read by fit)")
    p.add_argument("--plugins", type=object, default=None, help="plugin files or folders")
    return p


def split_options(argv: list[str], flags: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """(``flags`` with their values, everything else) of ``argv``."""
    own, rest, i = [], [], 0
    while i < len(argv):
        x = argv[i]
        if x in flags:
            own += argv[i:i + 2]
            i += 2
            continue
        (own if any(x.startswith(f + "=") for f in flags) else rest).append(x)
        i += 1
    return own, rest
