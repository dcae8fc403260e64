"""The ``dcdiag-daemon`` command line.

Every error a command raises on purpose (errors.py) ends here: one line on
stderr, and the exit status of its branch (exitcodes.py).  A usage error is
argparse's too, as one line and EX_USAGE (64), not its usage text and 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import __version__, compiled
from .commands import calibrate, check, dbc, faults, figure1, identify, monitor, profile, replay, run, simulate
from .errors import DcdiagError, UsageError
from .exitcodes import EXIT_OK, exit_status
from .reporting import one_line, under_journal


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises UsageError in place of printing its usage and exiting 2.

    Subcommands' parsers are of the same class (``add_subparsers`` makes them so).
    """

    def error(self, message: str):
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="dcdiag-daemon",
        description="Diagnose the DC-motor drives on a CAN bus by the identifiability criterion "
        "of their state-space model.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__} "
                        f"(per-frame path {'compiled' if compiled() else 'in plain Python'})")
    run.add_arguments(parser)
    parser.set_defaults(run=run.run_daemon)
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for command in (check, dbc, figure1, simulate, replay, monitor, faults, calibrate, identify, profile):
        command.add_subparser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.run(args)
    except DcdiagError as err:
        priority = "<3>" if under_journal() else ""  # journald reads it as LOG_ERR
        print(f"{priority}error: {one_line(str(err))}", file=sys.stderr)
        return exit_status(err)
    except BrokenPipeError:  # `check drives | head -3`, `monitor | head -1`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
