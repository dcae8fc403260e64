"""The event engine: the one path from frames to everything the daemon says.

Frames and the time go in (``on_frame``, ``tick``); alarm frames (through
the ``AlarmSender`` it is handed), journal lines and fault events (to its
observers) and a status snapshot come out; with a freeze recorder, the
frames around every raise of a drive go to a freeze-frame file, which the
history record of the raise names.  Asked (``trend``, by the daemon's
clock), it tells the observers each drive's drift, for the trend records
(``trends.jsonl``); a replay does not ask.  The live daemon, ``replay`` and
the benchmarks all drive this one object, so a replay says what the daemon
would have said: the same alarm frames for the same frames.  What is not
here belongs to a transport: opening and re-opening a bus (daemon.py),
reading a file (commands/replay.py).

The engine reads no clock: every call says what time it is.  Live that is
the wall clock; in a replay, the log's.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import asdict
from datetime import datetime, timezone

from .alarms import BUS_DRIVE_ID, AlarmSender
from .bus import error_frame_kinds
from .candump import CAN_ERR_FLAG
from .core.decision import FaultKind, Transition
from .core.diagnosis import FaultEvent
from .drivestate import DriveView, view_of
from .freeze.capture import BUS
from .freeze.recorder import FreezeRecorder
from .history import CLEAR, RAISE, TREND, FaultHistory, HistoryRecord, utc_timestamp
from .pipeline import Drive, Pipeline
from .status import EventLine, Snapshot, StatusTracker, describe_event, describe_trend, known_drift

log = logging.getLogger(__name__)

PERIODIC = 0.01  # s between silence checks and alarm flushes
UNHEALTHY_AFTER = 100  # consecutive frames that raised: the receive path is broken


class Observer:
    """Told what the engine decides; subclass and override what you need (each does nothing here)."""

    def on_line(self, line: EventLine) -> None:
        """A line for the operator (terminal, journal)."""

    def on_fault(self, drive: DriveView, event: FaultEvent, now: float) -> None:
        """A drive's fault raised or cleared (the history records it); ``drive`` as it is after it."""

    def on_bus_fault(self, bus: str, event: FaultEvent, freeze: str | None, message: str, now: float) -> None:
        """The bus's own fault (bus-off, DriveId 0) raised or cleared; ``freeze`` the raise's file, ``message``
        its line."""

    def on_trend(self, drive: DriveView, drift: dict[str, float], now: float) -> None:
        """A drive's drift against its profile (``status.known_drift``, never empty), every trend interval."""


class HistoryWriter(Observer):
    """Appends every raise and clear to the fault history; ``now`` is wall-clock time."""

    def __init__(self, history: FaultHistory):
        self.history = history

    def on_fault(self, drive: DriveView, event: FaultEvent, now: float) -> None:
        self.history.append(HistoryRecord(
            timestamp=utc_timestamp(datetime.fromtimestamp(now, timezone.utc)),
            drive=drive.name, node_id=drive.node_id, fault=event.kind.label,
            action=RAISE if event.transition is Transition.RAISE else CLEAR,
            metric=event.value, message=describe_event(drive.profile, event)[1],
            cause=(event.cause or None) if event.transition is Transition.RAISE else None,
            freeze=drive.freeze_file if event.transition is Transition.RAISE else None,
            drift=known_drift(drive.profile, drive.estimates) or None))

    def on_bus_fault(self, bus: str, event: FaultEvent, freeze: str | None, message: str, now: float) -> None:
        """The bus is recorded as a drive named after its interface, node id 0 (the alarm's DriveId)."""
        self.history.append(HistoryRecord(
            timestamp=utc_timestamp(datetime.fromtimestamp(now, timezone.utc)), drive=bus, node_id=BUS_DRIVE_ID,
            fault=event.kind.label, action=RAISE if event.transition is Transition.RAISE else CLEAR,
            metric=None, message=message, freeze=freeze))


class TrendWriter(Observer):
    """Appends every trend to the trends (a ``FaultHistory`` of ``trends.jsonl``, beside the fault history,
    which they must not share: rotated out with them, an active fault's raise would be forgotten at a restart);
    ``now`` is wall-clock time."""

    def __init__(self, trends: FaultHistory):
        self.trends = trends

    def on_trend(self, drive: DriveView, drift: dict[str, float], now: float) -> None:
        self.trends.append(HistoryRecord(
            timestamp=utc_timestamp(datetime.fromtimestamp(now, timezone.utc)), drive=drive.name,
            node_id=drive.node_id, fault=TREND, action=TREND, metric=None,
            message=describe_trend(drive.profile, drift), drift=drift))


class Engine:
    def __init__(self, pipeline: Pipeline, alarms: AlarmSender, bus: str, bitrate: int | None, now: float,
                 observers: Iterable[Observer] = (), wall: Callable[[float], float] = lambda now: now,
                 freeze: FreezeRecorder | None = None):
        """``wall(now)``: the wall-clock time of the engine's ``now``, for what is recorded or shown
        (lines, the history, the status's time).  Live, ``now`` is a monotonic clock, which no
        step of the wall clock moves; in a replay both are the log's time.  ``freeze``: the recorder
        of freeze frames, made for ``pipeline``'s drives; None keeps none."""
        self.wall = wall
        self.pipeline = pipeline
        self.freeze = freeze
        self.freeze_files: list[str | None] = [None] * len(pipeline.drives)  # each drive's latest
        # the cause each active fault's raise named, by drive (name, node id): a reload keeps a drive's
        self.causes: dict[tuple[str, int], dict[FaultKind, str]] = {}
        if freeze is not None:
            freeze.watch(pipeline)  # the pipeline keeps the frames, in the lookup it makes anyway
        self.alarms = alarms
        self.observers = list(observers)
        self.status = StatusTracker(len(pipeline.drives), bus, bitrate, now)
        self.bus_off = False
        self.failures_in_a_row = 0
        self._logged: set[tuple[str, type]] = set()
        self._next_periodic = self._next_silence_check = now
        self._judged_at_trend: dict[tuple[str, int], int] = {}  # each drive's steps judged at its last trend

    # -- in ------------------------------------------------------------------

    def on_frame(self, timestamp: float, can_id: int, data: bytes, is_extended: bool, is_remote: bool,
                 is_error: bool, now: float) -> None:
        """One received frame; ``timestamp`` is its own (the steps are timed by it), ``now`` the engine's time."""
        try:
            if is_error:
                self._error_frame(timestamp, can_id, data, now)
            else:
                if self.bus_off:
                    self._bus_fault(Transition.CLEAR, "frames flow again", timestamp, now)
                events = self.pipeline.on_frame(can_id, data, timestamp, is_extended, is_remote)
                if events:
                    self._emit(events, now)
            self.failures_in_a_row = 0
        except Exception as err:  # noqa: BLE001 - the receive path must never die quietly
            self.failures_in_a_row += 1
            self.caught("handling a frame", err, f"frame {can_id:#x} {bytes(data).hex()} at {timestamp}", now)

    def tick(self, now: float, heard_until: float | None) -> bool:
        """Periodic work; True when the alarm flush (every ``PERIODIC`` s of ``now``) was due.

        ``heard_until``: the bus is known quiet up to this time of the frames' clock, or None
        while the bus is not up (a dead bus silences every drive, and that is one bus event, not
        theirs).  Silence is checked every ``PERIODIC`` s of that clock, not of ``now``: a backlog
        in a queue must not look like drives that stopped, and a replay, whose only clock is the
        frames', checks at the very same moments as the daemon did.
        """
        try:
            if heard_until is not None and heard_until >= self._next_silence_check:
                self._next_silence_check = heard_until + PERIODIC
                events = self.pipeline.check_silence(heard_until)
                if events:
                    self._emit(events, now)
                if self.freeze is not None:
                    self._complete_freeze(heard_until, now)
            if now < self._next_periodic:
                return False
            self._next_periodic = now + PERIODIC
            self.alarms.flush(now)
        except Exception as err:  # noqa: BLE001
            self.caught("periodic work", err, "", now)
        return True

    def trend(self, now: float) -> None:
        """Tell the observers each drive's drift: of those whose fits have a level and that were judged
        since their last trend (a drive at rest or silent has nothing new to say, only the same figures)."""
        wall = self.wall(now)
        for view in self.drives():
            key = (view.name, view.node_id)
            drift = known_drift(view.profile, view.estimates)
            if not drift or self._judged_at_trend.get(key) == view.steps_judged:
                continue
            self._judged_at_trend[key] = view.steps_judged
            for observer in self.observers:
                try:
                    observer.on_trend(view, drift, wall)
                except Exception as err:  # noqa: BLE001 - a full disk must not stop the others
                    self.caught("recording a trend", err, view.name, now)

    def bus_up(self, now: float) -> None:
        """The bus is open, or back: silence counts from ``now``."""
        self.status.bus_state = "up"
        self.pipeline.resume(now)

    def interrupt(self) -> None:
        """The bus was down or gone: no step is assembled across the gap."""
        self.pipeline.interrupt()

    def replace_pipeline(self, pipeline: Pipeline, now: float) -> None:
        """New profiles (a reload, ``Pipeline(previous=)``); alarms, status and events carry on.

        The faults of drives it removed, or that no longer judge them, are cleared on the bus and
        in the history first: nothing else would ever clear them, and their alarms would repeat.
        """
        gone = [(drive, FaultEvent(now, kind, Transition.CLEAR, math.nan)) for drive, kind in pipeline.to_clear]
        if gone:
            self._emit(gone, now)  # with the old pipeline, which still holds these drives
        self.pipeline = pipeline
        self.status.replace_drives(len(pipeline.drives))
        self.freeze_files = [None] * len(pipeline.drives)
        if self.freeze is not None:
            self.freeze.replace([d.profile for d in pipeline.drives], pipeline.decoder)
            self.freeze.watch(pipeline)

    def restore(self, records: Iterable[HistoryRecord], now: float) -> list[HistoryRecord]:
        """Carry over the faults a history held active (a restart, even after kill -9).

        Each is active again without a raise, and its alarm repeats, until the drive is judged
        again: then cleared on the bus and in the history, or confirmed.  Returns the records
        of drives (name and node id) or faults these profiles no longer have: the caller clears them.
        """
        drives = {(d.profile.name, d.profile.node_id): d for d in self.pipeline.drives}
        kinds = {kind.label: kind for kind in FaultKind}
        unknown = []
        for record in records:
            drive = drives.get((record.drive, record.node_id))
            kind = kinds.get(record.fault)
            if drive is None or kind is None or not drive.diagnosis.carry_over(kind):
                unknown.append(record)
                continue
            metric = record.metric if record.metric is not None else math.nan
            if record.cause:
                self.causes.setdefault((record.drive, record.node_id), {})[kind] = record.cause
            self.alarms.carry_over(record.node_id, kind, metric, now)
            self.line(now, 4, f"CARRIED OVER {record.drive} (node {record.node_id}) {record.fault}: "
                      f"raised {record.timestamp}, active until judged again")
        return unknown

    # -- out -----------------------------------------------------------------

    def line(self, now: float, priority: int, text: str, keep: bool = True) -> None:
        """An operator line (syslog ``priority``) told to the observers; an event kept in the status if ``keep``."""
        wall = self.wall(now)
        line = self.status.add_event(wall, priority, text) if keep else EventLine(wall, priority, text)
        for observer in self.observers:
            observer.on_line(line)

    def drives(self) -> tuple[DriveView, ...]:
        return tuple(self._view(d, i) for i, d in enumerate(self.pipeline.drives))

    def _view(self, drive: Drive, index: int) -> DriveView:
        causes = self.causes.get((drive.profile.name, drive.profile.node_id), {})
        return view_of(drive, index, self.freeze_files[index], {k.label: c for k, c in causes.items()})

    def _note_cause(self, drive: Drive, event: FaultEvent) -> None:
        causes = self.causes.setdefault((drive.profile.name, drive.profile.node_id), {})
        if event.transition is Transition.RAISE and event.cause:
            causes[event.kind] = event.cause
        else:
            causes.pop(event.kind, None)

    def snapshot(self, now: float) -> Snapshot:
        return self.status.snapshot(self.wall(now), asdict(self.pipeline.counts), self.drives(),
                                    asdict(self.alarms.counts))

    def sample(self, now: float) -> None:
        """A status sample (sparklines, rates), a few times a second."""
        self.status.sample(now, self.pipeline.counts.received, self.drives())

    @property
    def healthy(self) -> bool:
        return self.failures_in_a_row < UNHEALTHY_AFTER

    def caught(self, where: str, err: Exception, context: str, now: float) -> None:
        """An exception survived: counted, logged once per place and kind, said in a line."""
        self.status.errors += 1
        key = (where, type(err))
        if key not in self._logged:
            self._logged.add(key)
            log.error("error %s (%s); counted, and logged once: %s", where, context, err, exc_info=err)
            self.line(now, 3, f"ERROR {where}: {type(err).__name__}: {err} (counted; logged once)")

    # -- inside --------------------------------------------------------------

    def _error_frame(self, timestamp: float, can_id: int, data: bytes, now: float) -> None:
        self.pipeline.on_error_frame()
        if self.freeze is not None:
            # error frames are frames: the bus's file has them, as candump writes them
            self.freeze.capture.keep_error(can_id | CAN_ERR_FLAG, data, timestamp)
        kinds = error_frame_kinds(can_id)
        counts = self.status.error_frames
        for kind in kinds:
            counts[kind] = counts.get(kind, 0) + 1
        if "bus_off" in kinds and not self.bus_off:
            self._bus_fault(Transition.RAISE, "bus-off: the controller has left the bus", timestamp, now)
        elif "restarted" in kinds and self.bus_off:
            self._bus_fault(Transition.CLEAR, "the controller restarted after bus-off", timestamp, now)

    def _bus_fault(self, transition: Transition, why: str, timestamp: float, now: float) -> None:
        """Fault 5 of the bus itself, with DriveId 0: raised on bus-off, cleared when it is back; recorded in
        the history, a raise with a freeze file of every frame around it.  The event is timed by the
        frame that told (``timestamp``), as a drive's by its step."""
        self.bus_off = transition is Transition.RAISE
        event = FaultEvent(timestamp, FaultKind.BUS, transition, math.nan)
        freeze = None
        if self.freeze is not None and self.bus_off:
            freeze = self._open_freeze(BUS, self.status.bus, event, now)
            if freeze is not None:
                self.status.freeze_files.append(freeze)
        priority, verb = (3, "RAISE") if self.bus_off else (5, "CLEAR")
        text = f"{verb} bus {self.status.bus} {FaultKind.BUS.label}: {why}"
        self.line(now, priority, text)
        wall = self.wall(now)
        for observer in self.observers:  # the history first, then the bus, as for a drive's fault
            try:
                observer.on_bus_fault(self.status.bus, event, freeze, text, wall)
            except Exception as err:  # noqa: BLE001 - a full disk must not silence the alarm
                self.caught("reporting a fault", err, f"bus {event}", now)
        self.alarms.submit(BUS_DRIVE_ID, event, now)

    def _emit(self, events: list[tuple[Drive, FaultEvent]], now: float) -> None:
        drives = self.pipeline.drives
        for drive, event in events:
            # the history first, then the bus: a kill -9 between them leaves a recorded fault whose
            # alarm a restart sends (carried over), never an alarm the history does not know
            try:
                index = drives.index(drive)
                if self.freeze is not None and event.transition is Transition.RAISE:
                    self.freeze_files[index] = self._open_freeze(index, drive.profile.name, event, now)
                self._note_cause(drive, event)
                view = self._view(drive, index)
                wall = self.wall(now)
                line = self.status.fault_event(view, event, wall)
                for observer in self.observers:
                    try:
                        observer.on_line(line)
                        observer.on_fault(view, event, wall)
                    except Exception as err:  # noqa: BLE001 - a full disk must not silence the alarm
                        self.caught("reporting a fault", err, f"{drive.profile.name} {event}", now)
            except Exception as err:  # noqa: BLE001
                self.caught("reporting a fault", err, f"{drive.profile.name} {event}", now)
            try:
                self.alarms.submit(drive.profile.node_id, event, now)
            except Exception as err:  # noqa: BLE001
                self.caught("sending an alarm", err, f"{drive.profile.name} {event}", now)


    def _open_freeze(self, index: int, name: str, event: FaultEvent, now: float) -> str | None:
        """The freeze-frame file of a raise of drive ``index`` (``BUS``: the bus) called ``name`` (the disk
        refusing is the writer's to say); None without one."""
        try:
            return self.freeze.on_raise(index, name, event)
        except Exception as err:  # noqa: BLE001 - evidence is kept where it can be, judging goes on
            self.caught("keeping freeze frames", err, f"{name} {event}", now)
            return None

    def _complete_freeze(self, heard_until: float, now: float) -> None:
        try:
            self.freeze.poll(heard_until)
        except Exception as err:  # noqa: BLE001
            self.caught("keeping freeze frames", err, "", now)

    def close(self) -> None:
        """At a stop: the freeze frames still open are completed with what they have."""
        if self.freeze is not None:
            self.freeze.close()


class Callbacks(Observer):
    """An observer of plain functions, for a caller that needs one or two."""

    def __init__(self, on_line: Callable[[EventLine], None] | None = None,
                 on_fault: Callable[[DriveView, FaultEvent, float], None] | None = None,
                 on_bus_fault: Callable[[str, FaultEvent, str | None, str, float], None] | None = None):
        self._on_line = on_line
        self._on_fault = on_fault
        self._on_bus_fault = on_bus_fault

    def on_line(self, line: EventLine) -> None:
        if self._on_line is not None:
            self._on_line(line)

    def on_fault(self, drive: DriveView, event: FaultEvent, now: float) -> None:
        if self._on_fault is not None:
            self._on_fault(drive, event, now)

    def on_bus_fault(self, bus: str, event: FaultEvent, freeze: str | None, message: str, now: float) -> None:
        if self._on_bus_fault is not None:
            self._on_bus_fault(bus, event, freeze, message, now)
