"""``dcdiag-daemon --bus CHANNEL``: the daemon itself.

Wires the loop to its production collaborators: python-can, the profiles,
the terminal or journal, sd_notify, the fault history and the signals.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from ..alarms import DEFAULT_MAX_RATE, DEFAULT_REPEAT_INTERVAL
from ..bus import BusConfigError, link_is_up, open_bus, resolve_settings
from ..codec import DEFAULT_NODE_ID
from ..core.decision import Transition
from ..daemon import Daemon, DaemonOptions, Hooks
from ..exitcodes import EXIT_CONFIG, EXIT_FAILURE, EXIT_OK
from ..history import FaultHistory, HistoryRecord, state_directory, utc_timestamp
from ..notify import Notifier, WatchdogPacer
from ..pipeline import Pipeline
from ..profiles import ProfileError, load_profiles
from ..reporting import LineReporter, under_journal
from ..status import describe_event, summary_line

DEFAULT_PROFILES = "/etc/dcdiag"
HISTORY_LINES = 10  # events read back from the history at start

log = logging.getLogger(__name__)


def default_profiles(environ=os.environ) -> str:
    """systemd's $CONFIGURATION_DIRECTORY when set, else /etc/dcdiag."""
    configured = environ.get("CONFIGURATION_DIRECTORY")
    return configured.split(":")[0] if configured else DEFAULT_PROFILES


def node_id(text: str) -> int:
    value = int(text, 0)
    if not 1 <= value <= 127:
        raise argparse.ArgumentTypeError(f"a CANopen node id is 1 to 127, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    bus = parser.add_argument_group("bus (flags win over CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, ~/.canrc, /etc/can.conf)")
    bus.add_argument("--bus", metavar="CHANNEL", help="CAN channel to judge, e.g. can0 or vcan0")
    bus.add_argument("--interface", metavar="NAME",
                     help="python-can interface (default: python-can's configuration, else socketcan)")
    bus.add_argument("--bitrate", type=int, metavar="N", help="bit rate in bit/s, for interfaces that set it")
    bus.add_argument("--listen-only", action="store_true", help="judge and report, but send no frame at all")
    daemon = parser.add_argument_group("daemon")
    daemon.add_argument("--profiles", nargs="+", metavar="PATH",
                        help=f"profile files or folders (default: $CONFIGURATION_DIRECTORY, else {DEFAULT_PROFILES})")
    daemon.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="N",
                        help=f"the daemon's own node id; alarms go out at 0x080 + N (default {DEFAULT_NODE_ID:#x})")
    daemon.add_argument("--max-alarm-rate", type=int, default=DEFAULT_MAX_RATE, metavar="N",
                        help=f"alarm frames per second at most, all drives together (default {DEFAULT_MAX_RATE})")
    daemon.add_argument("--alarm-repeat", type=float, default=DEFAULT_REPEAT_INTERVAL, metavar="S",
                        help=f"repeat an active fault's alarm every S seconds (default {DEFAULT_REPEAT_INTERVAL:g})")
    daemon.add_argument("--state-dir", metavar="DIR",
                        help="where the fault history is kept (default: $STATE_DIRECTORY, else /var/lib/dcdiag-daemon)")
    daemon.add_argument("--no-tui", action="store_true",
                        help="plain lines with syslog priorities, as under journald")


def _open_history(directory: Path) -> FaultHistory | None:
    """The fault history, or None (with a warning) where the directory cannot be written."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        writable = os.access(directory, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        print(f"warning: no fault history: cannot write {directory}; give --state-dir DIR", file=sys.stderr)
        return None
    return FaultHistory(directory)


def run_daemon(args: argparse.Namespace) -> int:
    plain = args.no_tui or under_journal() or not sys.stderr.isatty()
    reporter = LineReporter(plain=plain)
    notifier = Notifier.from_environment()
    paths = args.profiles or [default_profiles()]

    def config_error(message: str) -> int:
        print(f"<3>error: {message}" if plain else f"error: {message}", file=sys.stderr)
        notifier.status(f"configuration error: {message}")
        return EXIT_CONFIG

    try:
        settings = resolve_settings(args.bus, args.interface, args.bitrate)
        profiles = load_profiles(paths)
        start = time.time()
        pipeline = Pipeline(profiles, start)
    except (BusConfigError, ProfileError) as err:
        return config_error(str(err))

    history = _open_history(Path(args.state_dir) if args.state_dir else state_directory())
    pacer = WatchdogPacer.from_environment(notifier)

    def record(drive, event, now):
        if history is None:
            return
        history.append(HistoryRecord(
            timestamp=utc_timestamp(datetime.fromtimestamp(now, timezone.utc)),
            drive=drive.profile.name, node_id=drive.profile.node_id, fault=event.kind.label,
            action="raise" if event.transition is Transition.RAISE else "clear",
            metric=event.value, message=describe_event(drive, event)[1]))

    def reload(now):
        notifier.reloading()
        try:
            return Pipeline(load_profiles(paths), now)
        finally:
            notifier.ready()

    hooks = Hooks(
        on_line=reporter.line,
        on_fault=record,
        on_snapshot=lambda snap: notifier.status(summary_line(snap)),
        on_ready=lambda: notifier.ready(f"judging {len(profiles)} drives on {settings.describe()}"),
        on_tick=lambda now, healthy: pacer.maybe_ping(time.monotonic(), healthy),
        reload=reload,
    )
    options = DaemonOptions(node_id=args.node_id, listen_only=args.listen_only,
                            max_alarm_rate=args.max_alarm_rate, alarm_repeat=args.alarm_repeat)
    link_up = (lambda: link_is_up(settings.channel)) if settings.interface == "socketcan" else (lambda: None)
    daemon = Daemon(lambda ids: open_bus(settings, ids), pipeline, settings.describe(), settings.bitrate,
                    options, hooks, link_up=link_up)
    if history is not None:
        for old in history.recent(HISTORY_LINES):
            daemon.status.add_event(start, 6, f"history {old.timestamp} {old.action.upper()} {old.drive} {old.fault}")

    def on_stop(signum, frame):
        notifier.stopping()
        daemon.stop_requested.set()

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGHUP, lambda signum, frame: daemon.reload_requested.set())
    try:
        daemon.run()
    except Exception:  # noqa: BLE001 - a runtime failure: systemd restarts us
        log.exception("dcdiag-daemon failed")
        return EXIT_FAILURE
    finally:
        if history is not None:
            history.close()
    return EXIT_OK

