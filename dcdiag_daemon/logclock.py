"""The clock that silence and gaps are judged by, made from the frames' own timestamps.

A frame's timestamp is its time, except when it cannot be: one frame stamped
an hour ahead (a foreign node's clock, a damaged line of a log, ``inf``)
must not make every drive look silent for an hour and then stop silence
checks for the rest of the log; a log whose clock was stepped back 30 s must
not blind them for 30 s.  So a frame whose timestamp leaps more than
``leap`` seconds from the clock is held, not believed:

- if the next frames are back on the clock's timeline, the held ones were
  outliers: they are counted and take the clock's time;
- if ``confirm`` frames in a row agree with the leap, the log's clock has
  moved: a leap forward is time that passed (a bus that was silent, as a
  replay should report it); a leap back is a step of the recording clock,
  and the clock carries on from where it was (``offset`` takes the step).

Held frames come out in their order in :attr:`LogClock.ready` once decided:
a frame neither waits nor is lost, and no frame is judged at a time the log
has not settled.  The clock only ever moves forward.

Live, the daemon hands it the frames' times on the monotonic clock (the
kernel's wall-clock stamps shifted by the wall clock's offset when read),
so a step of the wall clock leaves at most the frames stamped before it
and read after it as outliers.  Pure: it reads no clock.
"""

from __future__ import annotations

import math
from typing import Any, Final

LEAP: Final = 1.0  # s from the clock beyond which a frame's timestamp is not believed at once
CONFIRM: Final = 16  # frames in a row on a new timeline that make it the log's


class LogClock:
    def __init__(self, leap: float = LEAP, confirm: int = CONFIRM):
        self.leap = leap
        self.confirm = confirm
        self.now = math.nan  # the clock: the latest time it has given a frame
        self.offset = 0.0  # added to every timestamp: the sum of the recording clock's steps back
        self.outliers = 0  # frames whose timestamps were not believed (they took the clock's time)
        self.steps_back = 0  # steps back of the recording clock, absorbed by offset
        self.leaps_forward = 0  # leaps forward confirmed: time that passed without a frame
        self.ready: list[tuple[float, Any]] = []  # (time, frame) decided, to be handled in this order
        self._held: list[tuple[float, Any]] = []  # (timestamp + offset, frame) since a leap
        self._held_last = math.nan

    def stamp(self, timestamp: float, frame: Any) -> float:
        """The time to judge ``frame`` at, or nan when it is held (then read :attr:`ready`).

        ``frame`` is anything; the clock keeps it only while it is held.
        """
        t = timestamp + self.offset
        now = self.now
        if not math.isfinite(t):  # inf, nan: no time at all
            if self._held:
                self._held.append((math.nan, frame))  # its turn comes with the frames around it
                return math.nan
            self.outliers += 1
            return now  # nan before the first frame: the caller drops it, counted here
        if now != now:
            self.now = t
            return t
        if self._held:
            return self._held_frame(t, frame)
        if -self.leap <= t - now <= self.leap:
            if t > now:
                self.now = t
            return t
        self._held.append((t, frame))
        self._held_last = t
        return math.nan

    @property
    def holding(self) -> bool:
        """Whether frames are held, waiting for the next ones to decide their time."""
        return bool(self._held)

    def advance(self, t: float) -> None:
        """Live, the bus was quiet up to ``t`` (its receive queue drained): frames after a silence
        are on time, not a leap.  Nothing held is decided by it."""
        if t > self.now or self.now != self.now:
            self.now = t

    def release(self) -> None:
        """The end of the frames: what is still held is decided as outliers (too few to confirm a leap)."""
        self._outliers_released()

    def _held_frame(self, t: float, frame: Any) -> float:
        if -self.leap <= t - self.now <= self.leap:  # back on the clock's timeline: the held ones leapt alone
            self._outliers_released()
            if t > self.now:
                self.now = t
            self.ready.append((t, frame))
            return math.nan
        if not -self.leap <= t - self._held_last <= self.leap:  # another leap: the held ones were outliers
            self._outliers_released()
            self._held.append((t, frame))
            self._held_last = t
            return math.nan
        self._held.append((t, frame))
        if t > self._held_last:
            self._held_last = t
        if len(self._held) >= self.confirm:
            self._confirmed()
        return math.nan

    def _outliers_released(self) -> None:
        self.outliers += len(self._held)
        self.ready.extend((self.now, frame) for _, frame in self._held)
        self._held.clear()

    def _confirmed(self) -> None:
        first = self._held[0][0]
        shift = 0.0
        if first < self.now:  # the recording clock stepped back: carry on from where the clock was
            shift = self.now - first
            self.offset += shift
            self.steps_back += 1
        else:
            self.leaps_forward += 1
        for t, frame in self._held:
            if t != t:  # a frame without a time among them: an outlier, at the time of the one before
                self.outliers += 1
                t = self.now
            else:
                t += shift
            if t > self.now:
                self.now = t
            self.ready.append((t, frame))
        self._held.clear()
