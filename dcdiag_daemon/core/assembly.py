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

A frame hands over its share of a step at once (``on_part``, with a ``Part``
made once per frame id); ``on_value`` hands over one role.  The open step is
a fixed list of values in the order of ``Sample``'s fields and a bit per
role that has arrived, so that nothing is allocated per frame.
"""

from __future__ import annotations

import math
from math import isnan
from collections.abc import Iterable, Sequence
from typing import NamedTuple

from .sample import ROLES, Sample

_GAP_STEPS = 1.5  # a step later than this many step times after the last breaks continuity
_SLOT = {role: slot for slot, role in enumerate(ROLES)}


class Part(NamedTuple):
    """The roles one frame carries of a drive's step: their bits, and (slot, index into the frame's values)."""

    mask: int
    slots: tuple[tuple[int, int], ...]


class StepAssembler:
    def __init__(self, roles: Iterable[str], step: float, sync: bool):
        self.roles = tuple(roles)
        self.step = step
        self.sync = sync
        self._complete = self.part(self.roles).mask
        self._half_step = step / 2
        self._gap = _GAP_STEPS * step
        self._values = [math.nan] * len(ROLES)  # by slot; a role the layout lacks (voltage) stays nan
        self._arrived = 0  # bits of the roles of the open step that have arrived
        self._opened = math.nan  # when the open step began; nan = no step open
        self._emitted = False  # the open (SYNC) step was already emitted
        self._last_time = -math.inf
        self.duplicates = 0
        self.incomplete = 0
        self.unsynchronised = 0

    def part(self, roles: Sequence[str], indices: Sequence[int] | None = None) -> Part:
        """A frame's share of a step: ``roles``, found at ``indices`` (default 0, 1, ...) of its values."""
        if not set(roles) <= set(self.roles):
            raise ValueError(f"roles {sorted(set(roles) - set(self.roles))} are not in this layout")
        indices = range(len(roles)) if indices is None else indices
        return Part(sum(1 << _SLOT[r] for r in set(roles)), tuple((_SLOT[r], i) for r, i in zip(roles, indices)))

    def reset(self) -> None:
        """Drop the open step and continuity (after the bus was down)."""
        self._arrived = 0
        self._opened = math.nan
        self._emitted = False
        self._last_time = -math.inf

    def on_sync(self, timestamp: float) -> None:
        """A SYNC frame: close the open step, open the next."""
        if not isnan(self._opened) and not self._emitted:
            self.incomplete += 1
        self._arrived = 0
        self._opened = timestamp
        self._emitted = False

    def on_value(self, role: str, value: float, timestamp: float) -> Sample | None:
        """One decoded measurement; returns the sample it completes, if any."""
        return self.on_part(self.part((role,)), [value], timestamp)

    def on_part(self, part: Part, values: list[float], timestamp: float) -> Sample | None:
        """The values of one frame's roles; returns the sample they complete, if any.

        Counts as ``on_value`` of each role in turn would: a frame's roles
        all share its timestamp, and no other frame carries them.
        """
        mask, slots = part
        if self.sync:
            if isnan(self._opened):
                self.unsynchronised += len(slots)
                return None
            if self._emitted:
                self.duplicates += len(slots)
                return None
            self.duplicates += (self._arrived & mask).bit_count()
        elif isnan(self._opened):
            self._opened = timestamp
        elif timestamp - self._opened > self._half_step:
            # the open step is stale: its missing roles are not coming
            self.incomplete += 1
            self._arrived = 0
            self._opened = timestamp
        else:
            self.duplicates += (self._arrived & mask).bit_count()
        store = self._values
        for slot, index in slots:
            store[slot] = values[index]
        self._arrived |= mask
        if self._arrived != self._complete:
            return None
        return self._emit()

    def _emit(self) -> Sample:
        time, values = self._opened, self._values
        sample = Sample(time, values[0], values[1], values[2], values[3], values[4], time - self._last_time <= self._gap)
        self._last_time = time
        if self.sync:
            self._emitted = True
        else:
            self._arrived = 0
            self._opened = math.nan
        return sample
