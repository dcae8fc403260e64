"""``dcdiag-daemon monitor``: the live view of a running daemon, read from its status socket.

Needs no rights on the bus, only the right to connect to the socket (the
daemon's group).  On a terminal it shows the same live view as the daemon's
own; on anything else (a pipe, a file) one summary line a second.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable
from typing import TextIO

from rich.console import Console

from ..errors import DcdiagError
from ..exitcodes import EXIT_FAILURE, EXIT_OK, exit_status
from ..liveview import FleetView, LiveView
from ..reporting import one_line
from ..sparkplug.settings import add_broker_arguments, subscriber_settings
from ..status_socket import DEFAULT_SOCKET_TEXT, default_socket_path, follow
from ..status import Snapshot, fleet_summary, summary_line
from . import add_command

SUMMARY_INTERVAL = 1.0  # s between summary lines off a terminal
FLEET_REDRAW = 0.25  # s between redraws of the fleet view


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "monitor", _do_monitor, "show the live view of a running daemon",
        "Follow a running dcdiag-daemon through its status socket and show its live view; "
        "needs no access to the bus. Off a terminal, print one summary line a second. "
        "Exits 0 on Ctrl-C, 1 when no daemon listens or it goes away.")
    parser.add_argument("--socket", metavar="PATH",
                        help=f"the daemon's status socket (default: {DEFAULT_SOCKET_TEXT})")
    fleet = parser.add_argument_group(
        "fleet (every gateway publishing to a broker, read-only; credentials from --mqtt-credentials FILE "
        "or $DCDIAG_MQTT_USERNAME/$DCDIAG_MQTT_PASSWORD)")
    fleet.add_argument("--mqtt", metavar="URL", help="follow the Sparkplug B edge nodes at mqtt://HOST[:PORT] "
                       "or mqtts://HOST[:PORT] instead of one daemon's socket")
    fleet.add_argument("--group", metavar="ID", help="only this Sparkplug group (default: every group)")
    add_broker_arguments(fleet)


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


def _do_fleet(args: argparse.Namespace) -> int:
    from ..sparkplug.fleet import FleetSubscriber  # paho and protobuf only where asked for

    try:
        subscriber = FleetSubscriber(subscriber_settings(args.mqtt, args.mqtt_ca, args.mqtt_credentials), args.group)
        subscriber.start()
    except DcdiagError as err:
        print(f"error: {one_line(str(err))}", file=sys.stderr)
        return exit_status(err)
    try:
        if sys.stdout.isatty():
            with LiveView(Console(), draw=lambda sections, events: FleetView(sections)) as view:
                while True:
                    view.update(subscriber.sections())
                    time.sleep(FLEET_REDRAW)
        while True:
            sys.stdout.write(fleet_summary(subscriber.sections()) + "\n")
            sys.stdout.flush()
            time.sleep(SUMMARY_INTERVAL)
    except KeyboardInterrupt:
        return EXIT_OK
    finally:  # a closed pipe (`| head -1`) is cli.main's to end quietly
        subscriber.close()


def _do_monitor(args: argparse.Namespace) -> int:
    if args.mqtt is not None:
        return _do_fleet(args)
    path = args.socket or default_socket_path()
    try:
        with follow(path) as snapshots:
            if sys.stdout.isatty():
                show_live(snapshots, Console())
            else:
                print_summaries(snapshots, sys.stdout)
    except KeyboardInterrupt:
        return EXIT_OK
    print(f"error: the dcdiag-daemon at {path} closed the connection (stopped or restarted)", file=sys.stderr)
    return EXIT_FAILURE
