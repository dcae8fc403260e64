"""Assembling the frames of one step into one ``Sample``.

A drive's measurements arrive in several frames, separately, late, twice or
not at all.  With a SYNC frame on the bus (CANopen), each SYNC opens a step
and the step is complete once every role has arrived after it; without one,
a step is complete once every role has arrived within half a step of the
first.  A step is emitted the moment it is complete, so the frame that
completes it is the frame that judges it.  Anything else is counted: a role
seen again in an open step (duplicate; the later value is kept, since the
earlier one may be a late frame of the step before), a step closed before it
was complete (incomplete), frames before the first SYNC (unsynchronised).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from .sample import Sample

_GAP_STEPS = 1.5  # a step later than this many step times after the last breaks continuity


class StepAssembler:
    def __init__(self, roles: Iterable[str], step: float, sync: bool):
        self.roles = tuple(roles)
        self.step = step
        self.sync = sync
        self._values: dict[str, float] = {}
        self._opened: float | None = None  # when the open step began; None = no step open
        self._emitted = False  # the open (SYNC) step was already emitted
        self._last_time = -math.inf
        self.duplicates = 0
        self.incomplete = 0
        self.unsynchronised = 0

    def reset(self) -> None:
        """Drop the open step and continuity (after the bus was down)."""
        self._values.clear()
        self._opened = None
        self._emitted = False
        self._last_time = -math.inf

    def on_sync(self, timestamp: float) -> None:
        """A SYNC frame: close the open step, open the next."""
        if self._opened is not None and not self._emitted:
            self.incomplete += 1
        self._values.clear()
        self._opened = timestamp
        self._emitted = False

    def on_value(self, role: str, value: float, timestamp: float) -> Sample | None:
        """One decoded measurement; returns the sample it completes, if any."""
        if self.sync:
            if self._opened is None:
                self.unsynchronised += 1
                return None
            if self._emitted or role in self._values:
                self.duplicates += 1
                if self._emitted:
                    return None
        elif self._opened is None:
            self._opened = timestamp
        elif timestamp - self._opened > self.step / 2:
            # the open step is stale: its missing roles are not coming
            self.incomplete += 1
            self._values.clear()
            self._opened = timestamp
        elif role in self._values:
            self.duplicates += 1
        self._values[role] = value
        if len(self._values) < len(self.roles):
            return None
        return self._emit()

    def _emit(self) -> Sample:
        time = self._opened
        v = self._values
        sample = Sample(
            time=time,
            current=v["current"],
            speed=v["speed"],
            position=v["position"],
            planned_speed=v["planned_speed"],
            voltage=v.get("voltage", math.nan),
            continuous=time - self._last_time <= _GAP_STEPS * self.step,
        )
        self._last_time = time
        if self.sync:
            self._emitted = True
        else:
            self._values = {}
            self._opened = None
        return sample
