"""``dcdiag-daemon monitor``: the live view of a running daemon, read from its status socket.

Needs no rights on the bus, only the right to connect to the socket (the
daemon's group).  On a terminal it shows the same live view as the daemon's
own; on anything else (a pipe, a file) one summary line a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterable
from typing import TextIO

from rich.console import Console

from ..exitcodes import EXIT_FAILURE, EXIT_OK
from ..liveview import LiveView
from ..status_socket import DEFAULT_RUNTIME_DIRECTORY, SOCKET_NAME, default_socket_path, follow
from ..status import Snapshot, summary_line

SUMMARY_INTERVAL = 1.0  # s between summary lines off a terminal


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "monitor",
        help="show the live view of a running daemon",
        description="Follow a running dcdiag-daemon through its status socket and show its live view; "
        "needs no access to the bus. Off a terminal, print one summary line a second. "
        "Exits 0 on Ctrl-C, 1 when no daemon listens or it goes away.",
    )
    parser.add_argument("--socket", metavar="PATH",
                        help=f"the daemon's status socket (default: $RUNTIME_DIRECTORY/{SOCKET_NAME}, "
                        f"else {DEFAULT_RUNTIME_DIRECTORY}/{SOCKET_NAME})")
    parser.set_defaults(run=_do_monitor)


def show_live(snapshots: Iterable[Snapshot], console: Console) -> None:
    with LiveView(console) as view:
        for snapshot in snapshots:
            view.update(snapshot)


def print_summaries(snapshots: Iterable[Snapshot], stream: TextIO, interval: float = SUMMARY_INTERVAL,
                    clock: Callable[[], float] = time.monotonic) -> None:
    """``summary_line`` of the first snapshot, then of the next one at least ``interval`` s later, ..."""
    printed = -float("inf")
    for snapshot in snapshots:
        now = clock()
        if now - printed >= interval:
            printed = now
            stream.write(summary_line(snapshot) + "\n")
            stream.flush()


def _do_monitor(args: argparse.Namespace) -> int:
    path = args.socket or default_socket_path()
    try:
        with follow(path) as snapshots:
            if sys.stdout.isatty():
                show_live(snapshots, Console())
            else:
                print_summaries(snapshots, sys.stdout)
    except KeyboardInterrupt:
        return EXIT_OK
    except BrokenPipeError:  # `monitor | head -1`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return EXIT_OK
    print(f"error: the dcdiag-daemon at {path} closed the connection (stopped or restarted)", file=sys.stderr)
    return EXIT_FAILURE
