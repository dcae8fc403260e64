"""The subcommands of ``dcdiag-daemon``: one module each, with ``add_subparser``."""

import argparse
import os

from ..errors import UsageError

LOG_CHANNEL = "vcan0"
"""The channel named in a log the tools write, as candump names it."""


def check_output_path(path: str, what: str) -> None:
    """A UsageError naming ``what`` unless a file can be written at ``path``: asked before the work, not after."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise UsageError(f"{what} {path}: is a folder; give a file name")
    if not os.path.isdir(folder):
        raise UsageError(f"{what} {path}: no folder {folder}")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"{what} {path}: the folder {folder} is not writable")


def seconds(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected seconds, 0 or more, got {text}")
    return value


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number, 1 or more, got {text}")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number above 0, got {text}")
    return value


def add_command(subparsers, name: str, run, summary: str, description: str, **options) -> argparse.ArgumentParser:
    """The parser of subcommand ``name``: ``summary`` in the list of commands, ``description`` in its --help."""
    parser = subparsers.add_parser(name, help=summary, description=description, **options)
    parser.set_defaults(run=run)
    return parser
