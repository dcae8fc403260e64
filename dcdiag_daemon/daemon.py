"""The daemon loop: receive, judge, alarm, report; survive the bus.

Everything with side effects is handed in (the bus opener, the clock, the
reporter, the notifier, the history), so the loop runs the same on a
machine-tool gateway, on a bench and in a test.  The receive path is the
main thread's own ``bus.recv`` loop, not a python-can ``Notifier`` thread,
which ends quietly when a listener raises (can.md).
"""

from __future__ import annotations

import errno
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import can

from .alarms import AlarmSender
from .bus import error_frame_kinds, filters_for, transmitter
from .core.decision import FaultKind, Transition
from .core.diagnosis import FaultEvent
from .errors import BusUnavailable
from .pipeline import Drive, Pipeline
from .status import EventLine, StatusTracker, summary_line

log = logging.getLogger(__name__)

POLL = 0.02  # s: the longest the loop blocks in recv, so periodic work and signals stay prompt
PERIODIC = 0.01  # s between silence checks and alarm flushes
SAMPLE = 0.25  # s between status samples (sparklines, rates)
UNHEALTHY_AFTER = 100  # consecutive frames that raised: the receive path is broken
BUS_DRIVE_ID = 0  # the DriveId of an alarm about the bus itself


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
    backoff: tuple[float, ...] = (0.2, 0.5, 1.0, 2.0, 5.0)


@dataclass
class Hooks:
    """Optional collaborators; each defaults to doing nothing."""

    on_line: Callable = lambda line: None  # an EventLine to print
    on_fault: Callable = lambda drive, event, now: None  # history
    on_snapshot: Callable = lambda snapshot: None  # live view, monitor socket, sd_notify STATUS
    on_ready: Callable = lambda: None
    on_tick: Callable = lambda now, healthy: None  # watchdog
    reload: Callable | None = None  # reload(now) -> a new Pipeline, or raises ProfileError


class Daemon:
    def __init__(self, open_bus: Callable[[list], can.BusABC], pipeline: Pipeline, bus_name: str,
                 bitrate: int | None, options: DaemonOptions, hooks: Hooks | None = None,
                 clock: Callable[[], float] = time.time, link_up: Callable[[], bool | None] = lambda: None):
        """``link_up()`` tells whether the interface is up where the OS can say (SocketCAN), else None."""
        self.open_bus = open_bus
        self.link_up = link_up
        self.pipeline = pipeline
        self.options = options
        self.hooks = hooks or Hooks()
        self.clock = clock
        now = clock()
        self.status = StatusTracker(pipeline, bus_name, bitrate, now)
        self.sender = AlarmSender(None, options.node_id, max_rate=options.max_alarm_rate,
                                  repeat_interval=options.alarm_repeat, clock=clock)
        self.bus: can.BusABC | None = None
        self.stop_requested = threading.Event()
        self.reload_requested = threading.Event()
        self._failures_in_a_row = 0
        self._logged: set[tuple[str, type]] = set()
        self._retry = 0
        self._next_open = now
        self._ready = False
        self._bus_time = now
        self._bus_off = False
        self._next_periodic = self._next_sample = now
        self._next_summary = now + options.summary_interval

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
        try:
            msg = self.bus.recv(timeout=POLL)
        except can.CanOperationError as err:
            self._bus_error(err)
            return
        if msg is None:
            self._bus_time = self.clock()  # the queue is drained: the bus is quiet up to now
            return
        # Silence is judged on the frames' own clock: a backlog in our queue must
        # not look like a drive that stopped talking.
        self._bus_time = msg.timestamp
        if self.status.bus_state != "up":
            self._bus_up(self.clock())
        try:
            self._handle(msg)
            self._failures_in_a_row = 0
        except Exception as err:  # noqa: BLE001 - the receive path must never die quietly
            self._failures_in_a_row += 1
            self._caught("handling a frame", err, f"frame {msg!r}")

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.pipeline.on_error_frame()
            kinds = error_frame_kinds(msg.arbitration_id)
            for kind in kinds:
                self.status.error_frames[kind] = self.status.error_frames.get(kind, 0) + 1
            if "bus_off" in kinds and not self._bus_off:
                self._bus_fault(Transition.RAISE, "bus-off: the controller has left the bus")
            elif "restarted" in kinds and self._bus_off:
                self._bus_fault(Transition.CLEAR, "the controller restarted after bus-off")
            return
        if self._bus_off:
            self._bus_fault(Transition.CLEAR, "frames flow again")
        events = self.pipeline.on_frame(msg.arbitration_id, msg.data, msg.timestamp,
                                        is_extended=msg.is_extended_id, is_remote=msg.is_remote_frame)
        if events:
            self._emit(events, self.clock())

    def _bus_fault(self, transition: Transition, why: str) -> None:
        """Fault 5 of the bus itself, with DriveId 0: raised on bus-off, cleared when it is back."""
        now = self.clock()
        self._bus_off = transition is Transition.RAISE
        self.sender.submit(BUS_DRIVE_ID, FaultEvent(now, FaultKind.BUS, transition, math.nan), now)
        priority, verb = (3, "RAISE") if self._bus_off else (5, "CLEAR")
        self._line(now, priority, f"{verb} bus {self.status.bus} {FaultKind.BUS.label}: {why}")

    def _emit(self, events: list[tuple[Drive, FaultEvent]], now: float) -> None:
        for drive, event in events:
            try:
                self.sender.submit(drive.profile.node_id, event, now)
                self.hooks.on_line(self.status.fault_event(drive, event, now))
                self.hooks.on_fault(drive, event, now)
            except Exception as err:  # noqa: BLE001
                self._caught("reporting a fault", err, f"{drive.profile.name} {event}")

    def _periodic(self, now: float) -> None:
        if now < self._next_periodic:
            return
        self._next_periodic = now + PERIODIC
        try:
            if self.reload_requested.is_set():
                self.reload_requested.clear()
                self._reload(now)
            if self.status.bus_state == "up":  # a dead bus silences every drive: that is one bus event
                events = self.pipeline.check_silence(self._bus_time)
                if events:
                    self._emit(events, now)
            self.sender.flush(now)
            if now >= self._next_sample:
                self._next_sample = now + SAMPLE
                if self.status.bus_state == "down" and self.link_up():
                    self._bus_up(now)  # up again, though no drive has spoken yet
                self.status.sample(now)
                self.hooks.on_snapshot(self.snapshot(now))
            if now >= self._next_summary:
                self._next_summary = now + self.options.summary_interval
                self.hooks.on_line(EventLine(now, 6, summary_line(self.snapshot(now))))
        except Exception as err:  # noqa: BLE001
            self._caught("periodic work", err, "")
        self.hooks.on_tick(now, self.healthy)

    @property
    def healthy(self) -> bool:
        return self._failures_in_a_row < UNHEALTHY_AFTER

    def snapshot(self, now: float):
        return self.status.snapshot(now, asdict(self.sender.counts))

    # -- the bus -----------------------------------------------------------

    def _open(self, now: float) -> None:
        try:
            self.bus = self.open_bus(self.pipeline.decoder.filter_ids())
        except (can.CanError, OSError) as err:
            delay = self.options.backoff[min(self._retry, len(self.options.backoff) - 1)]
            if self._retry == 0 or self.status.bus_state != "gone":
                self._line(now, 3, f"BUS {self.status.bus}: cannot open ({err}); retrying every {delay:g} s or sooner")
            self.status.bus_state = "gone"
            self._retry += 1
            self._next_open = now + delay
            return
        self._retry = 0
        self.sender.transmit = None if self.options.listen_only else transmitter(self.bus)
        self._bus_up(now)
        if not self._ready:
            self._ready = True
            self.hooks.on_ready()

    def _bus_error(self, err: can.CanOperationError) -> None:
        now = self.clock()
        if err.error_code == errno.ENETDOWN:
            # the socket stays bound and works again once the link is up
            if self.status.bus_state != "down":
                self.status.bus_state = "down"
                self.pipeline.interrupt()
                self._line(now, 3, f"BUS {self.status.bus} down: {err}")
            self.stop_requested.wait(POLL)
            return
        self._line(now, 3, f"BUS {self.status.bus} lost: {err}; re-opening")
        self.status.bus_state = "gone"
        self.pipeline.interrupt()
        self._close()
        self._next_open = now + self.options.backoff[0]

    def _bus_up(self, now: float) -> None:
        was = self.status.bus_state
        self.status.bus_state = "up"
        for drive in self.pipeline.drives:
            drive.diagnosis.last_seen = max(drive.diagnosis.last_seen, now)
        if was in ("down", "gone"):
            self._line(now, 5, f"BUS {self.status.bus} up")
        elif was == "opening":
            self._line(now, 6, f"BUS {self.status.bus} open; judging {len(self.pipeline.drives)} drives")

    def _close(self) -> None:
        if self.bus is not None:
            self.sender.transmit = None if self.options.listen_only else _no_bus
            try:
                self.bus.shutdown()
            except Exception as err:  # noqa: BLE001
                log.debug("closing the bus: %s", err)
            self.bus = None

    # -- reload ------------------------------------------------------------

    def _reload(self, now: float) -> None:
        if self.hooks.reload is None:
            return
        try:
            pipeline = self.hooks.reload(now)
        except Exception as err:  # noqa: BLE001 - a failed reload keeps the old profiles running
            self._line(now, 3, f"RELOAD failed, old profiles kept: {err}")
            return
        self.pipeline = pipeline
        self.status.replace_pipeline(pipeline)
        if self.bus is not None:
            self.bus.set_filters(filters_for(pipeline.decoder.filter_ids()))
        self._line(now, 5, f"RELOAD done: judging {len(pipeline.drives)} drives")

    # -- reporting ---------------------------------------------------------

    def _line(self, now: float, priority: int, text: str) -> None:
        self.hooks.on_line(self.status.add_event(now, priority, text))

    def _caught(self, where: str, err: Exception, context: str) -> None:
        self.status.errors += 1
        key = (where, type(err))
        if key not in self._logged:
            self._logged.add(key)
            log.error("error %s (%s); counted, and logged once: %s", where, context, err, exc_info=err)
            self._line(self.clock(), 3, f"ERROR {where}: {type(err).__name__}: {err} (counted; logged once)")
