"""``dcdiag-daemon --bus CHANNEL``: the daemon itself.

Wires the loop to its production collaborators: python-can, the profiles,
the terminal or journal, sd_notify, the fault history and the signals; and
``--demo``'s simulated machine, which plays its frames on a virtual bus.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import can
from rich.console import Console

from ..alarms import BUS_DRIVE_ID, DEFAULT_MAX_RATE, DEFAULT_REPEAT_INTERVAL
from .. import __version__, compiled
from ..bus import BusSettings, add_bus_arguments, link_is_up, open_bus, settings_from_args
from ..codec import DEFAULT_NODE_ID, SHIPPED_DRIVES, SYNC_ID, sync_data
from ..core.decision import FaultKind, Transition
from ..core.diagnosis import FaultEvent
from ..core.faults import Fault
from ..core.profile import DriveProfile
from ..core.simulator import DriveSimulator
from ..core.trajectory import preset
from ..daemon import DEFAULT_TREND_INTERVAL, Daemon, DaemonOptions, Hooks, steady_clock
from ..errors import BusError, DcdiagError
from ..exitcodes import EXIT_FAILURE, EXIT_OK, exit_status
from ..engine import Callbacks, HistoryWriter, TrendWriter
from . import positive_float, positive_int, seconds
from ..freeze.recorder import DEFAULT_AFTER, DEFAULT_BEFORE, FreezeRecorder
from ..freeze.store import DEFAULT_MAX_FILES, DEFAULT_MAX_MB, FREEZE_DIRECTORY, FreezeStore
from ..heartbeat import DEFAULT_HEARTBEAT_MS, MAX_HEARTBEAT_MS
from ..history import CLEAR, TRENDS_FILENAME, FaultHistory, HistoryRecord, state_directory, utc_timestamp
from ..liveview import LiveView
from ..notify import Notifier, WatchdogPacer
from ..pipeline import Pipeline
from ..profiles import load_profiles
from ..reporting import LineReporter, one_line, under_journal
from ..simulated_frames import FrameEncoder, SimulatedDrive, common_step
from ..sparkplug.settings import DEFAULT_RATE as DEFAULT_MQTT_RATE, add_broker_arguments
from ..sparkplug.settings import config_path as mqtt_config_path, resolve as resolve_mqtt
from ..status import clock_text, summary_line
from ..status_socket import DEFAULT_SOCKET_TEXT, StatusServer, StatusSocketError, default_socket_path

DEFAULT_PROFILES = "/etc/dcdiag"
DEMO_DURATION = 15.0  # s the demo runs without a terminal and without --duration
DEMO_CHANNEL = "dcdiag-demo"
FAULTY_AXIS = 1  # the second profile
FAULT_CYCLES = 3  # the faulty axis loops over three cycles, the fault in the second
JAM_TORQUE_SHARE = 1.5  # of the stall torque kM * I_max: more than the motor can give
SUBSTEPS = 5  # the drives' controllers at five times the telemetry rate keep the demo's start short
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


def heartbeat_ms(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_HEARTBEAT_MS:
        raise argparse.ArgumentTypeError(f"a heartbeat period is 0 (none) to {MAX_HEARTBEAT_MS} ms (CiA 301 "
                                         f"0x1017), got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    bus = add_bus_arguments(parser)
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
    daemon.add_argument("--heartbeat-ms", type=heartbeat_ms, default=DEFAULT_HEARTBEAT_MS, metavar="MS",
                        help="send a CiA 301 heartbeat (operational) at 0x700 + N every MS ms, after a boot-up "
                        f"message at start; 0: none; none with --listen-only (default {DEFAULT_HEARTBEAT_MS})")
    daemon.add_argument("--state-dir", metavar="DIR",
                        help="where the fault history is kept (default: $STATE_DIRECTORY, else /var/lib/dcdiag-daemon)")
    daemon.add_argument("--trend-interval", type=seconds, default=DEFAULT_TREND_INTERVAL, metavar="S",
                        help="record each drive's drift (R, kE, J against its profile) in trends.jsonl beside the "
                        "fault history every S seconds, where its fits know it and it was judged since; 0: never "
                        f"(default {DEFAULT_TREND_INTERVAL:g}, an hour)")
    freeze = parser.add_argument_group("freeze frames (the frames around every raise, under the state directory's "
                                       "freeze/)")
    freeze.add_argument("--freeze-before", type=seconds, default=DEFAULT_BEFORE, metavar="S",
                        help=f"keep S seconds of a drive's frames before each raise (default {DEFAULT_BEFORE:g})")
    freeze.add_argument("--freeze-after", type=seconds, default=DEFAULT_AFTER, metavar="S",
                        help=f"and S seconds after it (default {DEFAULT_AFTER:g})")
    freeze.add_argument("--freeze-max-files", type=positive_int, default=DEFAULT_MAX_FILES, metavar="N",
                        help=f"keep at most N freeze-frame files, the oldest go first (default {DEFAULT_MAX_FILES})")
    freeze.add_argument("--freeze-max-mb", type=positive_float, default=DEFAULT_MAX_MB, metavar="MB",
                        help=f"and at most MB megabytes of them (default {DEFAULT_MAX_MB:g})")
    daemon.add_argument("--status-socket", metavar="PATH",
                        help=f"where `dcdiag-daemon monitor` connects (default: {DEFAULT_SOCKET_TEXT})")
    daemon.add_argument("--no-tui", action="store_true",
                        help="plain lines with syslog priorities, as under journald")
    daemon.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    mqtt = parser.add_argument_group(
        "MQTT (Sparkplug B edge node; flags win over mqtt.conf beside the profiles; credentials from "
        "--mqtt-credentials FILE, $CREDENTIALS_DIRECTORY/mqtt or $DCDIAG_MQTT_USERNAME/$DCDIAG_MQTT_PASSWORD)")
    mqtt.add_argument("--mqtt", metavar="URL", help="publish to the broker at mqtt://HOST[:PORT] or mqtts://HOST[:PORT] "
                      "(default: off)")
    mqtt.add_argument("--mqtt-group", metavar="ID", help="Sparkplug group id (default: the host name)")
    mqtt.add_argument("--mqtt-node", metavar="ID", help="Sparkplug edge node id (default: the host name)")
    mqtt.add_argument("--mqtt-rate", type=float, metavar="HZ",
                      help=f"value updates (DDATA) per drive and second at most; raises and clears go at once "
                      f"(default {DEFAULT_MQTT_RATE:g})")
    add_broker_arguments(mqtt)
    daemon.add_argument("--demo", action="store_true",
                        help="judge a simulated three-axis machine on python-can's virtual bus (one axis jams); "
                        f"without a terminal and --duration it runs {DEMO_DURATION:g} s")


def _open_freeze(args: argparse.Namespace, directory: Path, pipeline: Pipeline, channel: str,
                 warn: Callable[[str], None]) -> FreezeRecorder:
    """The freeze-frame recorder under ``directory``/freeze, its store started (``store.removed_parts``)."""
    store = FreezeStore(directory / FREEZE_DIRECTORY, max_files=args.freeze_max_files,
                        max_bytes=int(args.freeze_max_mb * 1e6), channel=channel, warn=warn)
    store.start()
    return FreezeRecorder(store, [d.profile for d in pipeline.drives], pipeline.decoder,
                          args.freeze_before, args.freeze_after)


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


def _open_status_server(args: argparse.Namespace, plain: bool) -> StatusServer | None:
    """The status socket for `monitor`, or None where it cannot be served.

    Asked for (--status-socket, or $RUNTIME_DIRECTORY under the unit) and failing: a
    warning. By hand without /run/dcdiag-daemon, or the demo: quietly none.
    """
    path = Path(args.status_socket) if args.status_socket else default_socket_path()
    if not args.status_socket and (args.demo or (not os.environ.get("RUNTIME_DIRECTORY")
                                                 and not path.parent.is_dir())):
        return None
    try:
        return StatusServer(path)
    except StatusSocketError as err:
        prefix = "<4>" if plain else ""
        print(f"{prefix}warning: no status socket for `dcdiag-daemon monitor`: {err}; give --status-socket PATH",
              file=sys.stderr)
        return None


class _PriorityFormatter(logging.Formatter):
    """Log records as the daemon's own lines: with a ``<N>`` syslog priority in plain mode."""

    PRIORITIES = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}

    def __init__(self, plain: bool):
        super().__init__("%(name)s: %(message)s")
        self.plain = plain

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if not self.plain:
            return text
        prefix = f"<{self.PRIORITIES.get(record.levelno, 6)}>"
        return "\n".join(prefix + line for line in text.splitlines())  # a traceback too, line by line


def _configure_logging(plain: bool) -> None:
    """Records of the daemon's modules and of python-can go to stderr as the daemon's lines do.

    The daemon is the program here, not a library, so it configures the root logger.
    """
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_PriorityFormatter(plain))
    logging.basicConfig(level=logging.WARNING, handlers=[handler], force=True)
    # python-can logs every failed open at ERROR; the daemon says it once ("BUS ...: cannot open ...")
    logging.getLogger("can.interfaces.socketcan").setLevel(logging.CRITICAL)


def run_daemon(args: argparse.Namespace) -> int:
    plain = args.no_tui or under_journal() or not sys.stderr.isatty()
    _configure_logging(plain)
    reporter = LineReporter(plain=plain)
    notifier = Notifier.from_environment()
    paths = args.profiles or [default_profiles()]

    if args.demo:
        paths = args.profiles or [str(SHIPPED_DRIVES)]
    try:
        if args.demo:
            settings = BusSettings("virtual", DEMO_CHANNEL, None)
        else:
            settings = settings_from_args(args)
        profiles = load_profiles(paths)
        machine = _demo_machine(profiles) if args.demo else None
        clock = steady_clock()  # every period and timeout; the wall clock only for what is recorded or shown
        start = clock()
        pipeline = Pipeline(profiles, start)
        edge = _edge_node(args, paths)
    except DcdiagError as err:
        message = one_line(str(err))
        print(f"<3>error: {message}" if plain else f"error: {message}", file=sys.stderr)
        notifier.status(f"configuration error: {message}")
        return exit_status(err)

    history = trends = freeze = None
    if args.state_dir or not args.demo:  # the demo keeps no history unless asked
        directory = Path(args.state_dir) if args.state_dir else state_directory()
        history = _open_history(directory)
        if history is not None:  # kept beside it: the history names the files
            # the trends in their own file: however many, they rotate no raise of an active fault out
            trends = FaultHistory(directory, filename=TRENDS_FILENAME)
            freeze = _open_freeze(args, directory, pipeline, settings.channel,
                                  lambda text: daemon.engine.line(daemon.clock(), 4, f"FREEZE {text}"))
    status_server = _open_status_server(args, plain)
    # With a live view on the terminal the event lines are inside it, not scrolled on stderr.
    live = None if plain else LiveView(Console(stderr=True))
    pacer = WatchdogPacer.from_environment(notifier)

    faults_seen = []

    def on_fault(drive, event, now):
        faults_seen.append((drive.name, event, now))

    observers = [Callbacks(on_line=reporter.line if live is None else None, on_fault=on_fault)]
    if history is not None:
        observers.append(HistoryWriter(history))
    if trends is not None:
        observers.append(TrendWriter(trends))
    if edge is not None:
        observers.append(edge)  # a sink of the event engine: raises and clears at once

    def reload():
        notifier.reloading()
        return load_profiles(paths)

    def on_snapshot(snap):
        if edge is not None:
            snap = replace(snap, publisher=edge.counts_dict())
            edge.offer_snapshot(snap)
        notifier.status(summary_line(snap))
        if status_server is not None:
            status_server.publish(snap)
        if live is not None:
            live.update(snap)

    def on_ready():
        if history is not None:  # the bus is open: what it restores repeats, what it clears goes out
            _carry_over(daemon, history)
        notifier.ready(f"judging {len(profiles)} drives on {settings.describe()}")

    hooks = Hooks(
        on_snapshot=on_snapshot,
        on_ready=on_ready,
        on_tick=lambda now, healthy: pacer.maybe_ping(time.monotonic(), healthy),
        reload=reload,
        on_reloaded=notifier.ready,
    )
    options = DaemonOptions(node_id=args.node_id, listen_only=args.listen_only,
                            max_alarm_rate=args.max_alarm_rate, alarm_repeat=args.alarm_repeat,
                            heartbeat_ms=args.heartbeat_ms, trend_interval=args.trend_interval)
    link_up = (lambda: link_is_up(settings.channel)) if settings.interface == "socketcan" else (lambda: None)
    daemon = Daemon(lambda ids: open_bus(settings, ids), pipeline, settings.describe(), settings.bitrate,
                    options, hooks, clock=clock, link_up=link_up, observers=observers, freeze=freeze)
    if history is not None:
        for old in history.recent(HISTORY_LINES):
            daemon.engine.status.add_event(start, 6, f"history {old.timestamp} {old.action.upper()} {old.drive} "
                                           f"{old.fault}")
    if freeze is not None and freeze.store.removed_parts:
        daemon.engine.line(start, 5, f"FREEZE removed {freeze.store.removed_parts} incomplete freeze-frame "
                           f"file(s) a crash left in {freeze.store.directory}")
    if not compiled():  # installed without a C compiler: it judges the same, at about 3 x the CPU a frame
        daemon.engine.line(start, 4, "NOTE the per-frame path runs as plain Python, not compiled at install "
                           "(README: The compiled per-frame path)")

    def on_stop(signum, frame):
        notifier.stopping()
        daemon.stop_requested.set()

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    on_terminal = sys.stderr.isatty()

    def on_hangup(signum, frame):
        # SIGHUP is systemd's reload; but the daemon run by hand on a terminal that has
        # closed (its window, its ssh session) must stop, not carry on unseen.
        if on_terminal and not _terminal_alive():
            on_stop(signum, frame)
        else:
            daemon.reload_requested.set()

    signal.signal(signal.SIGHUP, on_hangup)
    duration = args.duration
    if args.demo and duration is None and not sys.stdout.isatty():
        duration = DEMO_DURATION
    if duration is not None:
        timer = threading.Timer(duration, daemon.stop_requested.set)
        timer.daemon = True
        timer.start()
    player_stop = threading.Event()
    if machine is not None:
        player_bus = can.Bus(DEMO_CHANNEL, interface="virtual", preserve_timestamps=True)
        player = threading.Thread(target=machine.play, args=(player_bus, player_stop), name="demo", daemon=True)
        player.start()
    if live is not None:
        live.start()
    if edge is not None:
        edge.start()
    try:
        daemon.run()
    except BusError:
        raise  # one line saying what failed (cli.main), exit 1: systemd restarts us
    except Exception:  # noqa: BLE001 - a runtime failure: systemd restarts us
        log.exception("dcdiag-daemon failed")
        return EXIT_FAILURE
    finally:
        if edge is not None:
            edge.stop()
        if live is not None:
            live.stop()
        if status_server is not None:
            status_server.close()
        if machine is not None:
            player_stop.set()
            player.join()
            player_bus.shutdown()
        daemon.engine.close()  # the freeze frames still open, completed with what they have
        if history is not None:
            history.close()
        if trends is not None:
            trends.close()
    if machine is not None or duration is not None:
        print("\n".join(closing_summary(daemon, faults_seen, machine)))
    return EXIT_OK


def _edge_node(args: argparse.Namespace, paths: list[str]):
    """The Sparkplug B edge node of --mqtt or mqtt.conf, not started; None when MQTT is off."""
    settings = resolve_mqtt(args.mqtt, args.mqtt_group, args.mqtt_node, args.mqtt_rate, args.mqtt_ca,
                            args.mqtt_credentials, mqtt_config_path(paths))
    if settings is None:
        return None
    from ..sparkplug.edge import EdgeNode  # paho and protobuf are loaded only where MQTT is on

    return EdgeNode(settings, __version__)


def _carry_over(daemon: Daemon, history: FaultHistory) -> None:
    """The faults the history holds active (a restart, even after kill -9): carried over, or cleared.

    Those of drives the profiles still judge stay active until judged again; those of a drive
    (or a fault) no longer judged are cleared on the bus and in the history at once: nothing
    would ever clear them, and a PLC would keep their alarm latched.
    """
    now = daemon.clock()
    kinds = {kind.label: kind for kind in FaultKind}
    for record in daemon.engine.restore(history.active(), now):
        kind = kinds.get(record.fault, FaultKind.CLEARED)
        daemon.engine.alarms.submit(record.node_id, FaultEvent(now, kind, Transition.CLEAR, math.nan), now)
        if kind is FaultKind.BUS and record.node_id == BUS_DRIVE_ID:  # a bus-off from before: the bus is new
            text = f"CLEAR bus {record.drive} {record.fault}: the bus was opened anew since it was raised"
        else:
            text = f"CLEAR {record.drive} (node {record.node_id}) {record.fault}: no longer judged by these profiles"
        daemon.engine.line(now, 5, text)
        try:
            history.append(HistoryRecord(timestamp=utc_timestamp(datetime.now(timezone.utc)), drive=record.drive,
                                         node_id=record.node_id, fault=record.fault, action=CLEAR, metric=None,
                                         message=text))
        except OSError as err:
            log.warning("fault history: cannot record the clear of %s %s: %s", record.drive, record.fault, err)


def _terminal_alive() -> bool:
    """Whether this process still has its controlling terminal (gone after a hang-up)."""
    try:
        os.close(os.open("/dev/tty", os.O_RDWR | os.O_NOCTTY))
        return True
    except OSError:
        return False


def _demo_machine(profiles) -> DemoMachine:
    print(f"simulating the machine's {len(profiles)} axes ...", file=sys.stderr)
    machine = DemoMachine(profiles)
    machine.prepare()
    return machine


def closing_summary(daemon: Daemon, faults_seen, machine: DemoMachine | None) -> list[str]:
    """What a run that ends by itself prints last: the drives, their faults, and the demo's jam."""
    snapshot = daemon.snapshot(time.time())
    lines = [f"summary: {summary_line(snapshot)}"]
    for d in snapshot.drives:
        lines.append(f"  {d.name} (node {d.node_id}): {d.steps_judged} steps judged, "
                     f"least eq. 19 value {d.minimum:.4g} (gamma {d.gamma:g}), state {d.state}")
    for name, event, now in faults_seen:
        lines.append(f"  {clock_text(now)} {event.transition.value} {name} {event.kind.label}")
    if machine is not None and machine.fault is not None:
        name, jam = machine.fault
        for started, ended in machine.fault_times():
            # on the frames' clock (the demo stamps each step with its schedule): the steps it took, not
            # how late a loaded machine handled them
            caught = [e.time for n, e, _ in faults_seen if n == name and e.transition is Transition.RAISE
                      and started <= e.time <= ended + 0.5]
            verdict = f"caught {caught[0] - started:.3f} s later on the frames' clock" if caught else "not caught"
            lines.append(f"  demo: {name} jammed ({jam.severity:g} N*m) at {clock_text(started)}: {verdict}")
    return lines


# ---------------------------------------------------------------------------
# The demo


class DemoMachine:
    """A simulated three-axis machine on python-can's virtual bus (``--demo``).

    Each axis plays its profile's work cycle; the second axis meets a jam it
    cannot overcome in the middle of its second cycle, for one second, and its
    loop of three cycles repeats.  The frames are simulated once, before the
    machine starts, and then played in real time, so the demo needs no more
    CPU than the daemon it shows.
    """

    def __init__(self, profiles: Sequence[DriveProfile], seed: int = 1):
        self.profiles = list(profiles)
        self.step = common_step([SimulatedDrive(p) for p in self.profiles])
        self.seed = seed
        self.loops: list[list[list[tuple[int, bytes, bool]]]] = []
        self.fault: tuple[str, Fault] | None = None
        # The jammed axis ends its loop behind the angle it started from (the jam held it back): at
        # each restart of its loop the angle would leap, a jump no drive makes, which the state
        # estimator's residual rightly calls a fault.  The demo leaves one of its steps out there.
        self.seamed_axis = FAULTY_AXIS % len(self.profiles)
        self.started = threading.Event()
        self.t0 = 0.0

    def _jam(self, profile: DriveProfile, cycle: float) -> Fault:
        """A collision at the middle of the second cycle's first cruise, lasting one second."""
        torque = JAM_TORQUE_SHARE * profile.motor.kM * profile.limits.current
        start = round(cycle + 0.35 * cycle, 3)
        return Fault("jam", round(torque, 2), start, start + 1.0)

    def prepare(self) -> None:
        """Simulate each axis's loop once (a few seconds of CPU)."""
        for index, profile in enumerate(self.profiles):
            cycle = preset(profile.trajectory, profile)
            cycles, faults = 1, ()
            if index == FAULTY_AXIS % len(self.profiles):
                cycles = FAULT_CYCLES
                jam = self._jam(profile, cycle.duration)
                faults = (jam,)
                self.fault = (profile.name, jam)
            steps = int(round(cycles * cycle.duration / self.step))
            telemetry = DriveSimulator(profile, cycle.repeat(cycles), faults=faults, seed=self.seed + index,
                                       substeps=SUBSTEPS).run(steps)
            self.loops.append(FrameEncoder(profile).encode_run(telemetry))

    def play(self, bus: can.BusABC, stop: threading.Event) -> None:
        """Send step after step in real time until ``stop``; a late step is sent at once, never skipped.

        ``bus`` should keep the frames' timestamps (virtual: preserve_timestamps=True).
        """
        sync = any(p.frames.sync for p in self.profiles)
        self.t0 = time.time()
        self.started.set()
        k = 0
        while not stop.is_set():
            t = self.t0 + k * self.step  # stamped with its schedule, as a drive's own clock would
            delay = t - time.time()
            if delay > 0 and stop.wait(delay):
                break
            if sync:
                bus.send(can.Message(timestamp=t, arbitration_id=SYNC_ID, data=sync_data(k), is_extended_id=False))
            for index, loop in enumerate(self.loops):
                if k and k % len(loop) == 0 and index == self.seamed_axis:
                    continue  # the seam: one step unsent, so that no step is judged across it
                for can_id, data, extended in loop[k % len(loop)]:
                    bus.send(can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended))
            k += 1

    def fault_times(self) -> list[tuple[float, float]]:
        """(start, end) wall-clock times of the jams played so far."""
        if self.fault is None or not self.started.is_set():
            return []
        name, jam = self.fault
        period = len(self.loops[FAULTY_AXIS % len(self.loops)]) * self.step
        elapsed = time.time() - self.t0
        times = []
        n = 0
        while n * period + jam.start <= elapsed:
            times.append((self.t0 + n * period + jam.start, self.t0 + n * period + jam.end))
            n += 1
        return times
