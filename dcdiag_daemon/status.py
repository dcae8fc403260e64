"""What the daemon shows: a status snapshot, built from the live objects, and its plain lines.

The snapshot is plain data (JSON-ready), so the terminal lines, the rich
live view and ``monitor`` over a socket all render the same thing.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from .core.decision import FaultKind, Transition
from .core.diagnosis import FaultEvent
from .core.model import det_state_matrix
from .core.profile import DriveProfile
from .drivestate import DriveView

BITS_PER_FRAME = 118  # an 8-byte 11-bit frame with typical stuffing (can.md)
SPARK_POINTS = 60
EVENT_LINES = 12
FREEZE_FILES = 3  # freeze-frame files a snapshot names


@dataclass(frozen=True)
class EventLine:
    time: float  # wall clock
    priority: int  # syslog: 3 err, 4 warning, 5 notice, 6 info
    text: str


@dataclass(frozen=True)
class DriveStatus:
    name: str
    node_id: int
    state: str  # ok, fault, at rest, no data, waiting
    current: float
    speed: float
    position: float
    planned_speed: float
    voltage: float
    det_a: float
    value: float  # eq. 19 value of the last step, nan when not evaluated
    window_min: float  # the paper's min over the decision window
    gamma: float
    steps_judged: int
    steps_per_s: float
    active: tuple[str, ...]
    not_evaluated: dict[str, int]
    malformed: dict[str, int]
    spark: tuple[float, ...]
    last_fault: str
    last_fault_time: float | None
    minimum: float = math.nan  # the least eq. 19 value judged since the start
    detectors: dict[str, float] = field(default_factory=dict)  # each detector's statistic of the last step, by kind
    estimates: dict[str, float] = field(default_factory=dict)  # what the detectors estimate of the drive, KIND/NAME
    drift: dict[str, float] = field(default_factory=dict)  # those of the motor's parameters against the profile's
    cause: str = ""  # what the detectors named as the cause of its active faults ("" where none)

    @property
    def margin(self) -> float:
        return self.value - self.gamma


@dataclass(frozen=True)
class Snapshot:
    time: float
    bus: str
    bus_state: str  # opening, up, down, gone, replay
    load_percent: float  # nan where the bitrate is unknown
    frames_per_s: float
    frames: dict[str, int]
    error_frames: dict[str, int]
    alarms: dict[str, int]
    errors: int  # exceptions caught on the receive path
    drives: tuple[DriveStatus, ...]
    events: tuple[EventLine, ...]
    publisher: dict[str, int] = field(default_factory=dict)  # MQTT (sparkplug/edge.py): what it sent, dropped
    freeze_files: tuple[str, ...] = ()  # the last freeze-frame files written, oldest first

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Snapshot":
        data = dict(data)
        data["drives"] = tuple(DriveStatus(**{**d, "active": tuple(d["active"]), "spark": tuple(d["spark"])})
                               for d in data["drives"])
        data["events"] = tuple(EventLine(**e) for e in data["events"])
        data["freeze_files"] = tuple(data.get("freeze_files", ()))
        return cls(**data)


@dataclass
class _DriveHistory:
    spark: deque = field(default_factory=lambda: deque(maxlen=SPARK_POINTS))
    judged_before: int = 0
    rate: float = 0.0
    last_fault: str = ""
    last_fault_time: float | None = None


class StatusTracker:
    """Keeps what a snapshot needs beyond the drives' own state: rates, sparklines, recent events."""

    def __init__(self, drives: int, bus: str, bitrate: int | None, now: float):
        self.bus = bus
        self.bitrate = bitrate
        self.bus_state = "opening"
        self.events: deque[EventLine] = deque(maxlen=EVENT_LINES)
        self.freeze_files: deque[str] = deque(maxlen=FREEZE_FILES)
        self.errors = 0
        self.error_frames: dict[str, int] = {}
        self._history = [_DriveHistory() for _ in range(drives)]
        self._rate_time = now
        self._frames_before = 0
        self.frames_per_s = 0.0

    def replace_drives(self, drives: int) -> None:
        self._history = [_DriveHistory() for _ in range(drives)]

    def add_event(self, now: float, priority: int, text: str) -> EventLine:
        line = EventLine(now, priority, text)
        self.events.append(line)
        return line

    def fault_event(self, drive: DriveView, event: FaultEvent, now: float) -> EventLine:
        history = self._history[drive.index]
        history.last_fault = event.kind.label if event.transition is Transition.RAISE else f"{event.kind.label} cleared"
        history.last_fault_time = now
        if event.transition is Transition.RAISE and drive.freeze_file is not None:
            self.freeze_files.append(drive.freeze_file)
        return self.add_event(now, *describe_event(drive.profile, event))

    def sample(self, now: float, received: int, drives: Sequence[DriveView]) -> None:
        """Called a few times a second: sparkline points and rates."""
        elapsed = now - self._rate_time
        if elapsed >= 1.0:
            self.frames_per_s = (received - self._frames_before) / elapsed
            self._frames_before = received
            for drive, history in zip(drives, self._history):
                history.rate = (drive.steps_judged - history.judged_before) / elapsed
                history.judged_before = drive.steps_judged
            self._rate_time = now
        for drive, history in zip(drives, self._history):
            history.spark.append(drive.judgement.value)

    def snapshot(self, now: float, frames: dict[str, int], drives: Sequence[DriveView],
                 alarms: dict[str, int]) -> Snapshot:
        load = math.nan if not self.bitrate else 100.0 * self.frames_per_s * BITS_PER_FRAME / self.bitrate
        return Snapshot(
            time=now, bus=self.bus, bus_state=self.bus_state, load_percent=load,
            frames_per_s=self.frames_per_s, frames=frames,
            error_frames=dict(self.error_frames), alarms=alarms, errors=self.errors,
            drives=tuple(_drive_status(d, h) for d, h in zip(drives, self._history)), events=tuple(self.events),
            freeze_files=tuple(self.freeze_files),
        )


def _drive_status(drive: DriveView, history: _DriveHistory) -> DriveStatus:
    p, s, judgement = drive.profile, drive.last_sample, drive.judgement
    nan = math.nan
    det_a = nan
    if s is not None and judgement.passed is not None and math.isfinite(judgement.value):
        det_a = det_state_matrix(p.motor, p.step, s.speed, s.planned_speed)
    return DriveStatus(
        name=p.name, node_id=p.node_id, state=drive.state,
        current=s.current if s else nan, speed=s.speed if s else nan, position=s.position if s else nan,
        planned_speed=s.planned_speed if s else nan, voltage=s.voltage if s else nan,
        det_a=det_a, value=judgement.value, window_min=drive.window_minimum, gamma=p.gamma,
        steps_judged=drive.steps_judged, steps_per_s=history.rate, active=tuple(k.label for k in drive.active),
        not_evaluated=dict(drive.not_evaluated), malformed=dict(drive.malformed),
        spark=tuple(history.spark), last_fault=history.last_fault, last_fault_time=history.last_fault_time,
        minimum=drive.minimum if drive.steps_judged else nan,
        detectors=dict(drive.statistics),
        estimates=dict(drive.estimates),
        drift=drift_of(p, drive.estimates),
        cause=drive.cause,
    )


DRIFT_PARAMETERS = ("R", "kE", "J")
"""The motor's parameters whose drift is shown: the online kfr is not yet within its target (docs/detection.md;
it can read below 0), and an operator would read it as the drive's."""


def drift_of(p: DriveProfile, estimates: dict[str, float]) -> dict[str, float]:
    """NAME -> estimate / nominal - 1 of each estimate ``KIND/NAME`` whose NAME is one of DRIFT_PARAMETERS:
    where the drive stands within its tolerance bands, a trend as it moves."""
    drift = {}
    for key, value in estimates.items():
        name = key.rpartition("/")[2]
        if name in DRIFT_PARAMETERS:
            drift[name] = value / getattr(p.motor, name) - 1.0
    return drift


def known_drift(p: DriveProfile, estimates: dict[str, float]) -> dict[str, float]:
    """``drift_of`` without the parameters whose fit has no level yet (nan), in DRIFT_PARAMETERS' order:
    what the history can record; empty until the fits settle."""
    drift = drift_of(p, estimates)
    return {name: drift[name] for name in DRIFT_PARAMETERS if math.isfinite(drift.get(name, math.nan))}


def describe_trend(p: DriveProfile, drift: dict[str, float]) -> str:
    """The line of a trend record: ``TREND x-axis (node 1): R +3.1 %, kE -0.4 %, J +1.2 %``."""
    values = ", ".join(f"{name} {drift_percent(value)} %" for name, value in drift.items())
    return f"TREND {p.name} (node {p.node_id}): {values}"


def drift_percent(value: float) -> str:
    """A drift in % to a tenth, signed: ``+3.1``; a drift that rounds to nothing is ``+0.0``, never ``-0.0``."""
    text = f"{100.0 * value:+.1f}"
    return "+0.0" if text == "-0.0" else text


def describe_event(p: DriveProfile, event: FaultEvent) -> tuple[int, str]:
    """(syslog priority, text) of a raise or clear of the drive of profile ``p``."""
    who = f"{p.name} (node {p.node_id})"
    kind = event.kind
    if event.transition is Transition.CLEAR:
        return 5, f"CLEAR {who} {kind.label}"
    if kind is FaultKind.UNIDENTIFIABLE:
        detail = f"eq. 19 value {event.value:.4g} <= gamma {p.gamma:g}"
    elif kind is FaultKind.LIMIT_EXCEEDED:
        detail = f"{event.value:.2f} x its technical limit"
    elif kind is FaultKind.NO_DATA:
        detail = f"no complete step for {event.value:.2f} s"
    elif kind in (FaultKind.RESISTANCE, FaultKind.FLUX):
        detail = event.cause or f"{event.value * 100:+.0f} %"
    elif kind is FaultKind.RESIDUAL:
        detail = f"the readings left the drive's model: innovations' chi-square {event.value:.3g} x its threshold"
    else:
        detail = f"metric {event.value:.4g}"
    return 3, f"RAISE {who} {kind.label}: {detail}"


def summary_line(snapshot: Snapshot) -> str:
    """The periodic one-line summary (terminal, journal, sd_notify STATUS=)."""
    judged = sum(d.steps_judged for d in snapshot.drives)
    faults = [f"{d.name}:{k}" for d in snapshot.drives for k in d.active]
    malformed = snapshot.frames["malformed"]
    parts = [
        f"bus {snapshot.bus} {snapshot.bus_state}",
        f"{len(snapshot.drives)} drives",
        f"{judged} steps judged",
        f"{snapshot.frames_per_s:.0f} frames/s",
        f"{snapshot.alarms.get('sent', 0)} alarms sent",
    ]
    if malformed:
        parts.append(f"{malformed} malformed")
    parts.append("faults: " + (", ".join(faults) if faults else "none"))
    return "; ".join(parts)


def fleet_summary(sections: Sequence[tuple[str, Snapshot]]) -> str:
    """One line of many gateways' snapshots (``monitor --mqtt``): gateways, drives, faults."""
    drives = [d for _, s in sections for d in s.drives]
    faults = [f"{title}/{d.name}:{k}" for title, s in sections for d in s.drives for k in d.active]
    online = sum(1 for _, s in sections if s.bus_state != "offline")
    return (f"{len(sections)} gateways ({online} online); {len(drives)} drives; "
            f"{sum(d.steps_judged for d in drives)} steps judged; faults: {', '.join(faults) if faults else 'none'}")


def clock_text(wall: float) -> str:
    return time.strftime("%H:%M:%S", time.localtime(wall))
