"""Turning per-step judgements into faults: debounce and hysteresis.

A detector judges each step: passed, failed, or not judged (standstill,
reversal, invalid input).  A ``Debouncer`` raises a fault when at least
``raise_count`` of the last ``window`` judged steps failed, and clears it only
after ``clear_count`` judged steps in a row passed; a clear forgives the
failures still in the window, so a new raise needs ``raise_count`` failing
steps after it (with ``clear_count`` below ``window`` they would otherwise
raise the fault again at the next step).  Steps that are not
judged change nothing: a fault raised before the drive came to rest stays
raised until the drive shows, by moving, that it is well again.
"""

from __future__ import annotations

import math
from enum import Enum, IntEnum

from .profile import DecisionSettings


class FaultKind(IntEnum):
    """Fault codes; the values are the ``Fault`` value table of drives/dcdiag.dbc."""

    CLEARED = 0
    UNIDENTIFIABLE = 1  # eq. 19 failed
    MEASURING_SYSTEM = 2  # the measuring system lost the accuracy eq. 17 assumes
    LIMIT_EXCEEDED = 3  # a technical limit of the drive (current, voltage, speed)
    NO_DATA = 4  # the drive's frames stopped
    BUS = 5  # the bus itself is down or in error
    RESIDUAL = 6  # the readings left the drive's model: the state estimator's innovations (chi-square)
    RESISTANCE = 7  # R stepped away from the drive's own recent level (online estimate)
    FLUX = 8  # kE = kM stepped away from the drive's own recent level (online estimate)

    @property
    def label(self) -> str:
        return self.name.lower()


class Transition(Enum):
    RAISE = "raise"
    CLEAR = "clear"


class Judgement:
    """One detector's word on one step: ``passed`` is None where it could not judge.

    A plain class, as ``Sample`` is and for the same reason: every detector
    makes one a step.
    """

    def __init__(self, passed: bool | None, value: float, reason: str = ""):
        self.passed = passed
        self.value = value
        self.reason = reason

    def __repr__(self) -> str:
        return f"Judgement(passed={self.passed!r}, value={self.value!r}, reason={self.reason!r})"


class Debouncer:
    """m-of-n raise, n-in-a-row clear; keeps the window's minimum value (eq. 19's min).

    The window is a ring of the last ``window`` judged steps (failed, value),
    overwritten in place: nothing is allocated per step.
    """

    def __init__(self, settings: DecisionSettings):
        self.settings = settings
        self.active = False
        self._size: int = settings.window
        self._raise_count: int = settings.raise_count
        self._clear_count: int = settings.clear_count
        self._failed: list[bool] = [False] * self._size
        self._values: list[float] = [math.nan] * self._size
        self._next = 0  # the ring's slot for the next judged step: the oldest once the ring is full
        self._filled = 0
        self._failures = 0
        self._passes_in_a_row = 0

    def reset(self) -> None:
        """Forget the window (after a gap); an active fault stays active."""
        self._next = self._filled = self._failures = self._passes_in_a_row = 0

    def _forgive(self) -> None:
        """Mark the window's failures passed: they were judged with the fault they raised."""
        failed = self._failed
        for i in range(self._size):
            failed[i] = False
        self._failures = 0

    @property
    def window_minimum(self) -> float:
        """min over the judged steps of the window, nan before the first."""
        return min(self._values[:self._filled]) if self._filled else math.nan

    def update(self, judgement: Judgement) -> Transition | None:
        """Account one step; return RAISE or CLEAR when the decision changes."""
        passed = judgement.passed
        if passed is None:
            return None
        slot = self._next
        if self._filled == self._size:
            if self._failed[slot]:  # the oldest, a failure, leaves the window
                self._failures -= 1
        else:
            self._filled += 1
        self._failed[slot] = not passed
        self._values[slot] = judgement.value
        self._next = slot + 1 if slot + 1 < self._size else 0
        if passed:
            self._passes_in_a_row += 1
        else:
            self._failures += 1
            self._passes_in_a_row = 0
        if not self.active and self._failures >= self._raise_count:
            self.active = True
            self._passes_in_a_row = 0
            return Transition.RAISE
        if self.active and self._passes_in_a_row >= self._clear_count:
            self.active = False
            self._forgive()
            return Transition.CLEAR
        return None
