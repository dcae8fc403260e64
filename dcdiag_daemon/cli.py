"""The ``dcdiag-daemon`` command line."""

from __future__ import annotations

import argparse
import sys

from . import __version__, compiled
from .commands import calibrate, check, figure1, monitor, replay, run, simulate


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcdiag-daemon",
        description="Diagnose the DC-motor drives on a CAN bus by the identifiability criterion "
        "of their state-space model.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__} "
                        f"(per-frame path {'compiled' if compiled() else 'in plain Python'})")
    run.add_arguments(parser)
    parser.set_defaults(run=run.run_daemon)
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for command in (check, figure1, simulate, replay, monitor, calibrate):
        command.add_subparser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
