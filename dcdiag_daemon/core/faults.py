"""Injectable faults of a DC feed drive (the catalogue of shared/design/method.md).

A fault spec, as the CLI takes it::

    <kind>[:<severity>][@<start>[-<end>]]

``start`` and ``end`` are times like ``5s`` or ``250ms``; without ``@`` the
fault is active from 0 s, without ``-<end>`` until the end of the run.
Each kind takes its severity in one form:

========================  ==============  =============================================
kind                      severity        effect on the true drive
========================  ==============  =============================================
resistance                x<factor>       R * factor
shorted-turns             x<factor>       effective turns * factor: kE = kM * factor,
                                          L * factor^2 (L grows with turns squared)
demagnetisation           x<factor>       kE = kM * factor
friction                  x<factor>       kfr * factor
inertia                   x<factor>       J * factor
jam                       <torque>Nm      opposing torque that holds the shaft when the
                                          motor cannot overcome it; never drives it back
lost-load                 x<factor>       J * factor and the trajectory's load torque -> 0
<ch>-sensor:gain          x<factor>       reading * factor (factor may be 0)
<ch>-sensor:offset        <value><unit>   reading + value; unit A, rad/s, rad for
                                          current, speed, position
<ch>-sensor:stuck         (none)          reading frozen at its value at fault start
<ch>-sensor:dropout       (none)          reading 0
========================  ==============  =============================================

``<ch>`` is ``current``, ``speed`` or ``position``.  Factors are positive
(a gain may be 0), a jam torque is positive, an offset may have either sign.
Examples: ``friction:x3@5s``, ``jam:2Nm@4s-6s``, ``speed-sensor:stuck@3s``,
``resistance:x1.3@2s``, ``current-sensor:offset:0.5A@1s``.

``str(fault)`` gives the canonical spec back: times in seconds, numbers in
their shortest exact form, so that ``parse_fault(str(f)) == f``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError

CHANNELS = ("current", "speed", "position")
"""Measuring channels in state order (I, omega, phi)."""

OFFSET_UNITS = {"current": "A", "speed": "rad/s", "position": "rad"}

FACTOR_KINDS = ("resistance", "shorted-turns", "demagnetisation", "friction", "inertia", "lost-load")
"""Kinds that change the true parameters by a factor; ``jam`` adds a torque."""

CATALOGUE = {
    "resistance": "winding or contact resistance rises (heat, brushes): R x factor, e.g. resistance:x1.3@2s",
    "shorted-turns": "shorted turns: kE = kM x factor, L x factor^2, e.g. shorted-turns:x0.9@2s",
    "demagnetisation": "magnets weaken: kE = kM x factor, e.g. demagnetisation:x0.8@2s",
    "friction": "bearing or gear friction rises: kfr x factor, e.g. friction:x3@5s",
    "inertia": "inertia reduced to the shaft changes: J x factor, e.g. inertia:x2@3s",
    "jam": "jam, collision, overload: opposing torque that holds the shaft, e.g. jam:2Nm@4s-6s",
    "lost-load": "broken coupling: J x factor and load torque -> 0, e.g. lost-load:x0.4@3s",
    **{
        f"{ch}-sensor:{mode}": description.format(ch=ch, unit=OFFSET_UNITS[ch])
        for ch in CHANNELS
        for mode, description in (
            ("gain", "{ch} reading x factor, e.g. {ch}-sensor:gain:x1.1@2s"),
            ("offset", "{ch} reading + offset, e.g. {ch}-sensor:offset:0.5{unit}@1s"),
            ("stuck", "{ch} reading frozen at its value at fault start, e.g. {ch}-sensor:stuck@3s"),
            ("dropout", "{ch} reading 0, e.g. {ch}-sensor:dropout@3s"),
        )
    },
}
"""Every fault kind with a one-line description and an example spec."""

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_TIME = re.compile(rf"^({_NUMBER})(ms|s)$")
_FACTOR = re.compile(rf"^x({_NUMBER})$")
_TORQUE = re.compile(rf"^({_NUMBER})Nm$")


class FaultSpecError(UsageError, ValueError):
    """A fault spec or a fault's fields that do not say a valid fault."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` from ``CATALOGUE``, active for start <= t < end (s).

    ``severity`` is the factor, the jam torque (N*m) or the offset (SI unit of
    the channel); it is None for stuck and dropout.  ``end`` None: to the end.
    """

    kind: str
    severity: float | None = None
    start: float = 0.0
    end: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in CATALOGUE:
            raise FaultSpecError(f"unknown fault kind {self.kind!r}; expected one of {', '.join(CATALOGUE)}")
        expected = _severity_form(self.kind)
        if expected is None:
            if self.severity is not None:
                raise FaultSpecError(f"{self.kind} takes no severity; got {self.severity}")
        elif self.severity is None or not math.isfinite(self.severity):
            raise FaultSpecError(f"{self.kind} needs a finite severity, {expected}; got {self.severity}")
        elif self.mode == "gain" and self.severity < 0.0:
            raise FaultSpecError(f"{self.kind} needs a factor >= 0; got {self.severity}")
        elif self.mode not in ("gain", "offset") and self.severity <= 0.0:
            raise FaultSpecError(f"{self.kind} needs a positive severity, {expected}; got {self.severity}")
        if not (math.isfinite(self.start) and self.start >= 0.0):
            raise FaultSpecError(f"{self.kind} needs a start time >= 0 s; got {self.start}")
        if self.end is not None and not (math.isfinite(self.end) and self.end > self.start):
            raise FaultSpecError(f"{self.kind} needs an end time after its start {self.start} s; got {self.end}")

    @property
    def channel(self) -> str | None:
        """The measuring channel of a sensor fault, None for a fault of the drive."""
        return self.kind.split("-sensor:")[0] if "-sensor:" in self.kind else None

    @property
    def mode(self) -> str | None:
        """gain, offset, stuck or dropout for a sensor fault, None for a fault of the drive."""
        return self.kind.split(":")[1] if self.channel else None

    def describe(self) -> str:
        """The canonical spec of this fault; ``parse_fault`` reads it back to an equal fault."""
        text = self.kind
        if self.severity is not None:
            text += ":" + _severity_text(self.kind, self.severity)
        text += f"@{_number(self.start)}s"
        if self.end is not None:
            text += f"-{_number(self.end)}s"
        return text

    __str__ = describe


def parse_fault(spec: str) -> Fault:
    """The fault a spec says (grammar in the module docstring); FaultSpecError names what is wrong."""
    text = spec.strip()
    what, at, when = text.partition("@")
    parts = what.split(":")
    kind_parts = 2 if parts[0].endswith("-sensor") else 1
    kind, rest = ":".join(parts[:kind_parts]), parts[kind_parts:]
    if kind not in CATALOGUE:
        raise FaultSpecError(
            f"fault spec {spec!r}: unknown fault {kind!r}; expected one of {', '.join(CATALOGUE)}"
        )
    if len(rest) > 1:
        raise FaultSpecError(f"fault spec {spec!r}: expected {kind}[:<severity>]@<start>[-<end>]")
    severity = _parse_severity(spec, kind, rest[0] if rest else None)
    start, end = _parse_interval(spec, when) if at else (0.0, None)
    try:
        return Fault(kind, severity, start, end)
    except FaultSpecError as err:
        raise FaultSpecError(f"fault spec {spec!r}: {err}") from err


def _severity_form(kind: str) -> str | None:
    """How a kind's severity is written, for messages; None where it takes none."""
    if kind in FACTOR_KINDS or kind.endswith(":gain"):
        return "a factor like 'x1.5'"
    if kind == "jam":
        return "a torque like '2Nm'"
    if kind.endswith(":offset"):
        return f"an offset like '0.5{_offset_unit(kind)}'"
    return None


def _offset_unit(kind: str) -> str:
    return OFFSET_UNITS[kind.split("-sensor:")[0]]


def _parse_severity(spec: str, kind: str, text: str | None) -> float | None:
    expected = _severity_form(kind)
    if text is None:
        if expected is not None:
            raise FaultSpecError(f"fault spec {spec!r}: {kind} needs a severity, {expected}")
        return None
    if expected is None:
        raise FaultSpecError(f"fault spec {spec!r}: {kind} takes no severity; got {text!r}")
    if kind == "jam":
        match = _TORQUE.match(text)
    elif kind.endswith(":offset"):
        match = re.match(rf"^({_NUMBER}){re.escape(_offset_unit(kind))}$", text)
    else:
        match = _FACTOR.match(text)
    if match is None:
        raise FaultSpecError(f"fault spec {spec!r}: severity {text!r} of {kind} should be {expected}")
    return float(match.group(1))


def _parse_interval(spec: str, text: str) -> tuple[float, float | None]:
    start_text, dash, end_text = _split_interval(text)
    return _parse_time(spec, start_text), (_parse_time(spec, end_text) if dash else None)


def _split_interval(text: str) -> tuple[str, str, str]:
    """Split '<start>-<end>' at the dash that follows a time unit (an exponent has a dash too)."""
    match = re.match(r"^(.*?s)-(.*)$", text)
    return (match.group(1), "-", match.group(2)) if match else (text, "", "")


def _parse_time(spec: str, text: str) -> float:
    match = _TIME.match(text)
    if match is None:
        raise FaultSpecError(f"fault spec {spec!r}: time {text!r} should be like '5s' or '250ms'")
    value = float(match.group(1))
    return value / 1000.0 if match.group(2) == "ms" else value


def _severity_text(kind: str, severity: float) -> str:
    if kind == "jam":
        return f"{_number(severity)}Nm"
    if kind.endswith(":offset"):
        return _number(severity) + _offset_unit(kind)
    return f"x{_number(severity)}"


def _number(value: float) -> str:
    """The shortest text that reads back to exactly ``value``; '5' rather than '5.0'."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


PARAMETERS = ("R", "L", "kE", "kM", "J", "kfr")
"""The fields of ``MotorParameters`` a drive fault may scale."""

_EXPONENTS = {
    "resistance": {"R": 1},
    "shorted-turns": {"L": 2, "kE": 1, "kM": 1},
    "demagnetisation": {"kE": 1, "kM": 1},
    "friction": {"kfr": 1},
    "inertia": {"J": 1},
    "lost-load": {"J": 1},
}
"""Each factor kind scales these parameters by factor**exponent."""

NEVER = np.iinfo(np.int64).max
"""The end tick of a fault without an end."""


@dataclass(frozen=True)
class DriveEffects:
    """What the active drive faults do to each run of a batch; arrays of shape (N,)."""

    factors: dict[str, np.ndarray]
    jam_torque: np.ndarray
    load_scale: np.ndarray


class FaultSchedule:
    """The faults of a batch of runs as arrays over the batch, on the simulator's clock.

    Times are rounded to whole ticks of ``tick`` s (the control substep), so
    a fault at 5 s starts at the same substep however 5 s is spelt in binary.
    A fault is active at tick i when start <= i < end.
    """

    def __init__(self, faults_per_run: Sequence[Sequence[Fault]], tick: float) -> None:
        self.runs = len(faults_per_run)
        rows = [(run, f) for run, faults in enumerate(faults_per_run) for f in faults]
        self._run = np.array([run for run, _ in rows], dtype=np.intp)
        self._severity = np.array([1.0 if f.severity is None else f.severity for _, f in rows])
        self._start = np.array([round(f.start / tick) for _, f in rows], dtype=np.int64)
        self._end = np.array([NEVER if f.end is None else round(f.end / tick) for _, f in rows], dtype=np.int64)
        self._stuck_value = np.full(len(rows), np.nan)
        kinds = [f.kind for _, f in rows]
        # Masks per kind, built once: the per-sample path only ANDs them.
        self._rows_of = {k: np.array([kind == k for kind in kinds], dtype=bool) for k in set(kinds)}
        drive = np.array([f.channel is None for _, f in rows], dtype=bool)
        self.events = np.unique(np.concatenate((self._start[drive], self._end[drive])))
        """Ticks at which the drive faults change, ascending (may include NEVER)."""
        self.has_sensor_faults = not drive.all()

    def _active_rows(self, tick: int, kind: str) -> np.ndarray:
        """Indices of the fault rows of ``kind`` active at ``tick``."""
        rows = self._rows_of.get(kind)
        if rows is None:
            return np.zeros(0, dtype=np.intp)
        return np.flatnonzero(rows & (self._start <= tick) & (tick < self._end))

    def drive_effects(self, tick: int) -> DriveEffects:
        """Parameter factors, jam torque and load scale of every run at ``tick``."""
        factors = {name: np.ones(self.runs) for name in PARAMETERS}
        for kind, exponents in _EXPONENTS.items():
            rows = self._active_rows(tick, kind)
            for name, power in exponents.items():
                np.multiply.at(factors[name], self._run[rows], self._severity[rows] ** power)
        jam = np.zeros(self.runs)
        rows = self._active_rows(tick, "jam")
        np.add.at(jam, self._run[rows], self._severity[rows])
        load_scale = np.ones(self.runs)
        load_scale[self._run[self._active_rows(tick, "lost-load")]] = 0.0
        return DriveEffects(factors, jam, load_scale)

    def apply_sensor_faults(self, tick: int, readings: dict[str, np.ndarray]) -> None:
        """Turn the readings of every channel (name -> (N,)) at ``tick`` into faulty ones, in place.

        Gains act before offsets; a stuck reading freezes what the sensor
        showed the first time it is read while the fault is active; a
        dropout reads 0 whatever else.
        """
        for channel, reading in readings.items():
            rows = self._active_rows(tick, f"{channel}-sensor:gain")
            np.multiply.at(reading, self._run[rows], self._severity[rows])
            rows = self._active_rows(tick, f"{channel}-sensor:offset")
            np.add.at(reading, self._run[rows], self._severity[rows])
            rows = self._active_rows(tick, f"{channel}-sensor:stuck")
            fresh = rows[np.isnan(self._stuck_value[rows])]
            self._stuck_value[fresh] = reading[self._run[fresh]]
            reading[self._run[rows]] = self._stuck_value[rows]
            reading[self._run[self._active_rows(tick, f"{channel}-sensor:dropout")]] = 0.0
