"""Assembling the frames of one step into one ``Sample``.

A drive's measurements arrive in several frames, separately, late, twice or
not at all.  With a SYNC frame on the bus (CANopen), each SYNC opens a step
and the step is complete once every role has arrived after it, in the
frames' order (their stamps may jitter across the SYNC's); without one, a
step is complete once every role has arrived within the tolerance of the
first.  A step is emitted the moment it is complete, so the frame that
completes it is the frame that judges it.  Anything else is counted: a role
seen again in an open step (duplicate; the later value is kept, since the
earlier one may be a late frame of the step before), a step closed before it
was complete (incomplete), frames before the first SYNC (unsynchronised).

A frame hands over its share of a step at once (``on_part``, with a ``Part``
made once per frame id); ``on_value`` hands over one role.  The open step is
a fixed list of values in the order of ``Sample``'s fields and a bit per
role that has arrived, so that nothing is allocated per frame.

Which steps follow each other (``Sample.continuous``: whatever looks across
steps starts afresh where one was lost) is told from the SYNC counter where
the SYNC carries one (CiA 301: one byte, 1 .. the producer's overflow value,
then 1 again): the counter's advance is the number of steps, however late or
early each SYNC was stamped; the stamps only decide how many turns of the
counter a long silence took, and a SYNC off its schedule by more than the
silence timeout follows a pause of its producer (its step is not T after
the last).  A SYNC without a counter is the next step when it is stamped
within the profile's tolerance of its schedule; later, the steps its
lateness spans were lost.  A step's time is that schedule, the step clock:
step n at origin + n * T, the origin the mean of the SYNCs' stamps less
their steps' n * T (the last ``_CLOCK_STEPS`` of them), so that a step's
time, and that of a fault raised on it, does not jitter with the gateway's
receive stamps.  The clock goes on over lost steps and silences; it starts
afresh, from one stamp, only at a SYNC off its schedule (by more than the
timeout with the counter, the tolerance without).  Without a SYNC a step's time is its first frame's
stamp, and a step more than T + tolerance after the last breaks continuity.
"""

from __future__ import annotations

import math
from math import isnan
from collections.abc import Iterable, Sequence
from typing import Final, NamedTuple

from .sample import ROLES, Sample

_CLOCK_STEPS: Final = 256  # SYNC stamps the step clock averages: their jitter shrinks by about sqrt(2 * 256)
_SLOT = {role: slot for slot, role in enumerate(ROLES)}


class Part(NamedTuple):
    """The roles one frame carries of a drive's step: their bits, and (slot, index into the frame's values)."""

    mask: int
    slots: tuple[tuple[int, int], ...]


class StepAssembler:
    def __init__(self, roles: Iterable[str], step: float, sync: bool, tolerance: float | None = None,
                 sync_counter: int = 240, timeout: float = math.inf):
        """``tolerance``: how far a step's stamp may stray from its schedule (None: half a step);
        ``sync_counter``: the SYNC counter's overflow value, where it wraps to 1; ``timeout``: the
        profile's silence ("no data") timeout: a SYNC later than that after its schedule follows a
        pause of the SYNC producer, whatever its counter says, and its step is not T after the last."""
        self.roles = tuple(roles)
        self.step = step
        self.sync = sync
        self.tolerance = step / 2 if tolerance is None else tolerance
        self.sync_counter = sync_counter
        self.timeout = timeout
        self._complete = self.part(self.roles).mask
        self._gap = step + self.tolerance
        self._values = [math.nan] * len(ROLES)  # by slot; a role the layout lacks (voltage) stays nan
        self._arrived = 0  # bits of the roles of the open step that have arrived
        self._opened = math.nan  # when the open step began; nan = no step open
        self._emitted = False  # the open (SYNC) step was already emitted
        self._last_time = -math.inf  # without SYNC: the time of the last step emitted
        # with SYNC: the step clock and the steps' numbers on it
        self._origin = math.nan  # step n is at origin + n * step; nan: no SYNC since the start or a reset
        self._averaged = 0  # SYNC stamps averaged into the origin since the clock (re)started
        self._number = 0  # the open step's
        self._last_number = -2  # the last step emitted's; the next one is continuous
        self._counter = 0  # the last SYNC's counter; 0: it carried none
        self._afresh = False  # the open step does not follow the last one (steps lost, a pause): judged afresh
        self.duplicates = 0
        self.incomplete = 0
        self.unsynchronised = 0
        self.lost = 0  # steps whose SYNC never came, as the counter or the stamps say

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
        self._origin = math.nan
        self._number = 0
        self._last_number = -2
        self._counter = 0

    def on_sync(self, timestamp: float, counter: int = 0) -> None:
        """A SYNC frame, with the CiA 301 counter it carries (0: none): close the open step, open the next."""
        if not 1 <= counter <= self.sync_counter:
            counter = 0  # none, or not one this profile's counter can be: the stamps tell the steps
        step = self.step
        origin = self._origin
        if isnan(origin):
            steps, afresh, restart = 0, True, True
        else:
            elapsed = timestamp - (origin + self._number * step)  # since the previous step, on the step clock
            if counter and self._counter:
                wrap = self.sync_counter
                advance = (counter - self._counter) % wrap
                # that many steps, or whole turns of the counter more: the time that passed says how many
                turns = (elapsed / step - advance) / wrap
                # round() is a call through the interpreter, compiled (setup.py); within half a turn it is 0
                steps = advance + (wrap * max(0, round(turns)) if not -0.5 <= turns <= 0.5 else 0)
                if steps == 0:
                    return  # the same SYNC again (a log's duplicate): its step goes on
                # off its schedule by more than the timeout: the clock starts afresh from this stamp
                off = elapsed - steps * step
                restart = abs(off) > self.timeout
                # late by that much, it follows a pause of the producer: its step is not T after the last;
                # nor where the silence was so long that the turns were a guess.  Early by that much
                # (frames received faster than the profile's step: a log played as a burst, a producer
                # on another period), the counter still says which step it is: the steps go on
                afresh = off > self.timeout or 2 * elapsed > wrap * step
            elif elapsed - step <= self.tolerance:
                steps, afresh, restart = 1, False, False
            else:
                steps, afresh = max(2, round(elapsed / step)), True  # a guess: the steps its lateness spans
                restart = abs(elapsed - steps * step) > self.tolerance  # off the schedule
            self.lost += steps - 1
        if not isnan(self._opened) and not self._emitted:
            self.incomplete += 1
        self._counter = counter
        number = self._number = self._number + steps
        if restart:
            origin = timestamp - number * step
            self._averaged = 1
        else:
            # on the schedule, after lost steps too: the clock goes on (one stamp would bring its jitter back)
            averaged = self._averaged = min(self._averaged + 1, _CLOCK_STEPS)
            origin += (timestamp - (origin + number * step)) / averaged
        self._origin = origin
        self._afresh = afresh
        self._arrived = 0
        self._opened = origin + number * step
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
            repeated = self._arrived & mask
            if repeated:  # int.bit_count is a method call through the interpreter, compiled: only where needed
                self.duplicates += repeated.bit_count()
        elif isnan(self._opened):
            self._opened = timestamp
        elif timestamp - self._opened > self.tolerance:
            # the open step is stale: its missing roles are not coming
            self.incomplete += 1
            self._arrived = 0
            self._opened = timestamp
        else:
            repeated = self._arrived & mask
            if repeated:
                self.duplicates += repeated.bit_count()
        store = self._values
        for slot, index in slots:
            store[slot] = values[index]
        self._arrived |= mask
        if self._arrived != self._complete:
            return None
        return self._emit()

    def _emit(self) -> Sample:
        time, values = self._opened, self._values
        if self.sync:
            continuous = self._number == self._last_number + 1 and not self._afresh
            self._last_number = self._number
            self._emitted = True
        else:
            continuous = time - self._last_time <= self._gap
            self._last_time = time
            self._arrived = 0
            self._opened = math.nan
        return Sample(time, values[0], values[1], values[2], values[3], values[4], continuous)
