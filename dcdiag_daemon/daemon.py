"""The daemon loop: receive from the bus, hand the engine the frames and the time; survive the bus.

Judging, alarms and reporting are the event engine's (engine.py), the same
one a replay drives.  Everything with side effects is handed in (the bus opener, the clock, the
reporter, the notifier, the history), so the loop runs the same on a
machine-tool gateway, on a bench and in a test.  The receive path is the
main thread's own ``bus.recv`` loop, not a python-can ``Notifier`` thread,
which ends quietly when a listener raises (can.md).
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from .alarms import AlarmSender
from .bus import filters_for, transmitter
from .engine import Engine, Observer
from .freeze.recorder import FreezeRecorder
from .heartbeat import DEFAULT_HEARTBEAT_MS, Heartbeat
from .logclock import LogClock
from .errors import BusUnavailable
from .pipeline import Pipeline
from .reloader import Reloader, why as reason
from .status import summary_line

log = logging.getLogger(__name__)

POLL = 0.02  # s: the longest the loop blocks in recv, so periodic work and signals stay prompt
SAMPLE = 0.25  # s between status samples (sparklines, rates)
WALL_STEP = 0.1  # s the wall clock may move against the monotonic one before it counts as stepped
# s between a drive's trend records (trends.jsonl): a drift takes weeks to months; hourly, the trends' own 6 MB
# (records of about 300 bytes) reach about 80 days back for 10 drives, every 10 minutes only about two weeks
DEFAULT_TREND_INTERVAL = 3600.0


def _no_bus(can_id: int, data: bytes) -> None:
    """The transmitter while the bus is being re-opened: an alarm due now is dropped, and counted."""
    raise BusUnavailable("no bus: it is being re-opened")


@dataclass
class DaemonOptions:
    node_id: int
    listen_only: bool = False
    max_alarm_rate: int = 20
    alarm_repeat: float = 5.0
    summary_interval: float = 5.0
    heartbeat_ms: int = DEFAULT_HEARTBEAT_MS  # the CiA 301 heartbeat's period; 0: none
    trend_interval: float = DEFAULT_TREND_INTERVAL  # s between the engine's trends (trends.jsonl's records); 0: none
    backoff: tuple[float, ...] = (0.2, 0.5, 1.0, 2.0, 5.0)


@dataclass
class Hooks:
    """Optional collaborators of the loop; each defaults to doing nothing."""

    on_snapshot: Callable = lambda snapshot: None  # live view, monitor socket, sd_notify STATUS
    on_ready: Callable = lambda: None
    on_tick: Callable = lambda now, healthy: None  # watchdog
    reload: Callable | None = None  # reload() -> the profiles to judge now, or raises; run off the loop (reloader.py)
    on_reloaded: Callable = lambda: None  # a reload is over, done or failed (sd_notify READY=1)


def steady_clock(wall: Callable[[], float] = time.time) -> Callable[[], float]:
    """The monotonic clock, reading what ``wall`` read when it was made: it never steps."""
    offset = wall() - time.monotonic()
    return lambda: time.monotonic() + offset


class Daemon:
    def __init__(self, open_bus: Callable[[list], can.BusABC], pipeline: Pipeline, bus_name: str,
                 bitrate: int | None, options: DaemonOptions, hooks: Hooks | None = None,
                 clock: Callable[[], float] | None = None, link_up: Callable[[], bool | None] = lambda: None,
                 observers: Iterable[Observer] = (), wall: Callable[[], float] = time.time,
                 freeze: FreezeRecorder | None = None):
        """``link_up()`` tells whether the interface is up where the OS can say (SocketCAN), else None.

        ``observers`` hear every line and fault event (the terminal, the history); ``freeze``
        keeps the frames around every raise (engine.py).

        ``clock`` times every period, timeout and rate (default: ``steady_clock``, which no
        step of the wall clock moves); ``wall`` is only for what is recorded or shown, and
        the clock the frames are stamped on (the kernel's SocketCAN stamps, python-can's).
        """
        self.open_bus = open_bus
        self.link_up = link_up
        self.options = options
        self.hooks = hooks or Hooks()
        self.clock = clock = clock or steady_clock(wall)
        self.wall = wall
        now = clock()
        sender = AlarmSender(None if options.listen_only else _no_bus, options.node_id,
                             max_rate=options.max_alarm_rate, repeat_interval=options.alarm_repeat, clock=clock)
        self.engine = Engine(pipeline, sender, bus_name, bitrate, now, observers, wall=lambda now: wall(),
                             freeze=freeze)
        # none listen-only, which sends no frame at all
        self.heartbeat = (Heartbeat(options.node_id, options.heartbeat_ms / 1000)
                          if options.heartbeat_ms and not options.listen_only else None)
        self.log_clock = LogClock()
        self._wall_offset = self._offset_before = now - wall()
        self.reloader = Reloader(self.hooks.reload) if self.hooks.reload is not None else None
        self._reload_again = False  # asked while one ran: the files may have changed since it read them
        self.bus: can.BusABC | None = None
        self.stop_requested = threading.Event()
        self.reload_requested = threading.Event()
        self._retry = 0
        self._next_open = now
        self._ready = False
        self._heard_until = now  # the bus is known quiet up to here, on the frames' clock
        self._quiet_from, self._quiet_for = now, 0.0  # since the latest frame (or the bus up), waited in vain
        self._next_sample = now
        self._next_summary = now + options.summary_interval
        self._next_trend = now + options.trend_interval  # none at the start: the fits have no level yet

    # -- the loop ----------------------------------------------------------

    def run(self) -> None:
        try:
            while not self.stop_requested.is_set():
                now = self.clock()
                if self.bus is None:
                    if now >= self._next_open:
                        self._open(now)
                    else:
                        self.stop_requested.wait(min(POLL, self._next_open - now))
                else:
                    self._receive()
                self._periodic(self.clock())
        finally:
            self._close()

    def _receive(self) -> None:
        waited_from = self.clock()
        try:
            msg = self.bus.recv(timeout=POLL)
        except can.CanOperationError as err:
            self._bus_error(err)
            return
        # Silence is judged on the frames' own clock: a backlog in our queue must
        # not look like a drive that stopped talking.
        now = self.clock()
        log_clock = self.log_clock
        if msg is None:
            # The queue stayed empty while we waited: the bus was quiet for that long after the
            # latest frame, and only for that long.  "Up to now" would make frames stamped behind our
            # clock (a sender late on its schedule, an adapter's batches) look like silence, and a
            # wait that overran its timeout (this process descheduled on a loaded CPU) proves nothing
            # beyond it: the frames sent meanwhile are in the queue, not missing.  Nor beyond now:
            # frames stamped ahead of our clock keep the margin they always had.
            self._quiet_for += min(now - waited_from, POLL)
            quiet_until = min(self._quiet_from + self._quiet_for, now + log_clock.offset)
            self._heard_until = max(self._heard_until, quiet_until)
            if not log_clock.holding:
                log_clock.advance(self._heard_until)
            return
        if self.engine.status.bus_state != "up":
            self._bus_up(now)
        # The frames' stamps moved onto the daemon's clock by the wall clock's offset from it, kept
        # as it is but for a step: a steady offset keeps the frames' own spacing.  The frames stamped
        # before a step and read after it (a backlog) keep the offset before it: each frame takes
        # the one that puts it nearer its reading, as no frame comes from the future.  The offset is
        # read between two readings of our clock: a thread preempted between them (a loaded CPU)
        # would see a step that is not one, so a reading that took long says nothing.
        wall = self.wall()
        read = self.clock() - now
        offset = now + read / 2 - wall
        if abs(offset - self._wall_offset) > WALL_STEP and read < WALL_STEP / 2:
            self._offset_before, self._wall_offset = self._wall_offset, offset
        t = msg.timestamp + self._wall_offset
        before = msg.timestamp + self._offset_before
        if abs(before - now) < abs(t - now):
            t = before
        if not log_clock.holding and t - log_clock.now > log_clock.leap and abs(t - now) <= log_clock.leap:
            # a frame on our own clock's time after a long silence: the quiet counted by the waits
            # (each at most POLL, above) fell behind it on a slow machine, but the frame itself says
            # that time has come; it is no leap, which the log clock would hold until more frames came
            log_clock.advance(t)
        t = log_clock.stamp(t, msg)
        if t == t:
            self._frame(t, msg, now)
        if log_clock.ready:
            for t, held in log_clock.ready:
                self._frame(t, held, now)
            log_clock.ready.clear()

    def _frame(self, t: float, msg: can.Message, now: float) -> None:
        if t > self._heard_until:
            self._heard_until = t
        if t > self._quiet_from:
            # the quiet counts from the latest frame's time, not from a quiet already counted: a sender
            # behind its schedule leaves gaps that, added up, would run ahead of its frames
            self._quiet_from = t
        self._quiet_for = 0.0
        self.engine.on_frame(t, msg.arbitration_id, msg.data, msg.is_extended_id,
                             msg.is_remote_frame, msg.is_error_frame, now)

    def _periodic(self, now: float) -> None:
        engine = self.engine
        if self.heartbeat is not None and engine.healthy:
            self.heartbeat.tick(now)  # on every pass, not only at the engine's: it keeps its own period
        up = self.engine.status.bus_state == "up"
        if not engine.tick(now, self._heard_until if up else None):
            return
        try:
            if self.reload_requested.is_set():
                self.reload_requested.clear()
                self._start_reload(now)
            if self.reloader is not None and self.reloader.running:
                self._finish_reload(now)
            if now >= self._next_sample:
                self._next_sample = now + SAMPLE
                if self.engine.status.bus_state == "down" and self.link_up():
                    self._bus_up(now)  # up again, though no drive has spoken yet
                engine.sample(now)
                self.hooks.on_snapshot(engine.snapshot(now))
            if now >= self._next_summary:
                self._next_summary = now + self.options.summary_interval
                engine.line(now, 6, summary_line(engine.snapshot(now)), keep=False)
            interval = self.options.trend_interval
            if interval and now >= self._next_trend:
                # on a grid from the start: a late pass delays its own trend, not every one after it
                self._next_trend += ((now - self._next_trend) // interval + 1) * interval
                engine.trend(now)
        except Exception as err:  # noqa: BLE001
            engine.caught("periodic work", err, "", now)
        self.hooks.on_tick(now, engine.healthy)

    @property
    def healthy(self) -> bool:
        return self.engine.healthy

    def snapshot(self, now: float):
        return self.engine.snapshot(now)

    # -- the bus -----------------------------------------------------------

    def _open(self, now: float) -> None:
        try:
            self.bus = self.open_bus(self.engine.pipeline.decoder.filter_ids())
        except (can.CanError, OSError) as err:
            delay = self.options.backoff[min(self._retry, len(self.options.backoff) - 1)]
            if self._retry == 0 or self.engine.status.bus_state != "gone":
                self.engine.line(now, 3, f"BUS {self.engine.status.bus}: cannot open ({err}); "
                                 f"retrying every {delay:g} s or sooner")
            self.engine.status.bus_state = "gone"
            self._retry += 1
            self._next_open = now + delay
            return
        self._retry = 0
        self.engine.alarms.transmit = None if self.options.listen_only else transmitter(self.bus)
        if self.heartbeat is not None:
            self.heartbeat.transmit = transmitter(self.bus)
        self._bus_up(self.clock())  # silence counts from when the bus is open, which may take a while
        if not self._ready:
            self._ready = True
            self.hooks.on_ready()

    def _bus_error(self, err: can.CanOperationError) -> None:
        now = self.clock()
        if err.error_code == errno.ENETDOWN:
            # the socket stays bound and works again once the link is up
            if self.engine.status.bus_state != "down":
                self.engine.status.bus_state = "down"
                self.engine.interrupt()
                self.engine.line(now, 3, f"BUS {self.engine.status.bus} down: {err}")
            self.stop_requested.wait(POLL)
            return
        self.engine.line(now, 3, f"BUS {self.engine.status.bus} lost: {err}; re-opening")
        self.engine.status.bus_state = "gone"
        self.engine.interrupt()
        self._close()
        self._next_open = now + self.options.backoff[0]

    def _bus_up(self, now: float) -> None:
        was = self.engine.status.bus_state
        self.engine.bus_up(now)
        # silence counts from here: the time the bus was down or gone was no drive's
        self._quiet_from, self._quiet_for = max(self._heard_until, now + self.log_clock.offset), 0.0
        if was in ("down", "gone"):
            self.engine.line(now, 5, f"BUS {self.engine.status.bus} up")
        elif was == "opening":
            self.engine.line(now, 6, f"BUS {self.engine.status.bus} open; judging {len(self.engine.pipeline.drives)} drives")

    def _close(self) -> None:
        if self.bus is not None:
            self.engine.alarms.transmit = None if self.options.listen_only else _no_bus
            if self.heartbeat is not None:
                self.heartbeat.transmit = None  # none due while there is no bus, and none after the stop
            try:
                self.bus.shutdown()
            except Exception as err:  # noqa: BLE001
                log.debug("closing the bus: %s", err)
            self.bus = None

    # -- reload ------------------------------------------------------------

    def _start_reload(self, now: float) -> None:
        if self.reloader is not None and not self.reloader.start(now):
            self._reload_again = True

    def _finish_reload(self, now: float) -> None:
        """Take a finished reload: the profiles were loaded in the reloader's thread, the state moves here."""
        answer = self.reloader.poll(now)
        if answer is None:
            return
        self._take_reload(*answer, now)
        self.hooks.on_reloaded()
        if self._reload_again:
            self._reload_again = False
            self._start_reload(now)

    def _take_reload(self, profiles, why: str | None, now: float) -> None:
        if why is None:
            try:
                pipeline = Pipeline(profiles, now, previous=self.engine.pipeline)
            except Exception as err:  # noqa: BLE001 - a failed reload keeps the old profiles running
                why = reason(err)
        if why is not None:
            self.engine.line(now, 3, f"RELOAD failed, old profiles kept: {why}")
            return
        self.engine.replace_pipeline(pipeline, now)
        if self.bus is not None:
            self.bus.set_filters(filters_for(pipeline.decoder.filter_ids()))
        self.engine.line(now, 5, f"RELOAD done: judging {len(pipeline.drives)} drives")
