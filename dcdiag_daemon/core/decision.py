"""Turning per-step judgements into faults: debounce and hysteresis.

A detector judges each step: passed, failed, or not judged (standstill,
reversal, invalid input).  A ``Debouncer`` raises a fault when at least
``raise_count`` of the last ``window`` judged steps failed, and clears it only
after ``clear_count`` *informative* passing steps with no *confirming*
failure among them; a clear forgives the failures still in the window, so a
new raise needs ``raise_count`` failing steps after it (with ``clear_count``
below ``window`` they would otherwise raise the fault again at the next
step).  Steps that are not judged change nothing: a fault raised before the
drive came to rest stays raised until the drive shows, by moving, that it is
well again.

A fault clears only on evidence that it is gone, gathered where it would
show.  Each judgement names the operating condition of its step as a bit of
an int (``condition``: the plan accelerating or steady, the speed band...;
the detector says which).  The debouncer keeps the conditions of the
failures that raised the fault and of those that confirm it while it is
active, and a passing step counts toward the clear only where its condition
is one of them.  An overload seen only while the drive speeds up fails each
ramp and passes at cruise: the cruise's passes are no evidence, the fault
stays raised across the moves and clears after ``clear_count`` passing steps
of ramps.  A failure *confirms* the fault where the window then holds
``raise_count`` failures (the rule that raised it); a lone failure, as a
serviceable drive shows now and then (eq. 19 at the start of each ramp), is
not evidence that the fault is still there and does not undo the evidence
that it is gone: where informative steps are few (a ramp's), they would
otherwise never add up.  A pass of condition 0 is evidence of nothing (a
frozen reading agrees with anything that stands still); ``ANY_CONDITION`` (the
default, every bit) counts for every fault.  A fault active without a
failure seen (carried over a restart) counts every pass of a condition other
than 0.
"""

from __future__ import annotations

import math
from enum import Enum, IntEnum
from typing import Final

from .profile import DecisionSettings, DriveProfile

ANY_CONDITION: Final = -1
"""Every bit set: a judgement whose detector tells no condition is evidence for any fault's clear."""

STEADY_SHARE: Final = 0.05
"""The plan counts as steady while it changes by less than this share of the nominal motor's
current-limited acceleration kM*I_max/J: the torque it asks for acceleration is then within the
share of the stall torque that friction and load take anyway."""
HIGH_SPEED_SHARE: Final = 0.5
"""The plan's speed band splits at this share of the nominal speed."""
PLAN_CONDITIONS: Final = 6
"""Bits ``PlanConditions`` uses: three motions times two speed bands."""


class FaultKind(IntEnum):
    """Fault codes; the values are the ``Fault`` value table of drives/dcdiag.dbc."""

    CLEARED = 0
    UNIDENTIFIABLE = 1  # eq. 19 failed
    MEASURING_SYSTEM = 2  # the measuring system lost the accuracy eq. 17 assumes
    LIMIT_EXCEEDED = 3  # a technical limit of the drive (current, voltage, speed)
    NO_DATA = 4  # the drive's frames stopped
    BUS = 5  # the bus itself is down or in error
    RESIDUAL = 6  # the readings left the drive's model: the state estimator's innovations (chi-square)
    # Cause kinds (7-14): a raise names what moved; core.isolation picks the one the estimates point to
    RESISTANCE = 7  # R stepped away from the drive's own recent level (online estimate)
    FLUX = 8  # kE = kM stepped away from the drive's own recent level (online estimate)
    FRICTION = 9  # kfr stepped away from the drive's own recent level
    INERTIA = 10  # J rose from the drive's own recent level
    LOAD = 11  # an overload beyond what the profile allows, or a lost load (J dropped: a broken coupling)
    CURRENT_SENSOR = 12  # the current reading's gain or offset moved
    SPEED_SENSOR = 13  # the speed reading's gain or offset moved, or it stuck or dropped out
    POSITION_SENSOR = 14  # the angle reading left the integral of the speed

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

    def __init__(self, passed: bool | None, value: float, reason: str = "", condition: int = ANY_CONDITION):
        self.passed = passed
        self.value = value
        self.reason = reason
        self.condition = condition

    def __repr__(self) -> str:
        return (f"Judgement(passed={self.passed!r}, value={self.value!r}, reason={self.reason!r}, "
                f"condition={self.condition!r})")


class PlanConditions:
    """A step's operating condition from the drive's plan: one bit of six.

    Bit ``2 * motion + band``: motion 0 steady, 1 speeding up (|omega*| rising),
    2 slowing down; with ``speed_bands``, band 1 where |omega*(k+1)| >=
    HIGH_SPEED_SHARE * the nominal speed, 0 below (without, always 0).  What
    the plan asks decides what a step can show of the drive: the torque of an
    acceleration (an overload, a larger inertia, a drive that lags) shows only
    while the plan speeds up, and a speed limit only at speed.  The same
    numbers are what ``core.judging`` gives whole runs.
    """

    def __init__(self, profile: DriveProfile, speed_bands: bool = True):
        m = profile.motor
        self.steady_change = STEADY_SHARE * m.kM * profile.limits.current / m.J * profile.step
        """The change of |omega*| per step below which the plan is steady (rad/s)."""
        self.high_speed = HIGH_SPEED_SHARE * profile.nominal_speed if speed_bands else math.inf

    def index(self, planned_before: float, planned: float) -> int:
        """The condition's bit number (0 to PLAN_CONDITIONS - 1) of a step planned omega*(k) -> omega*(k+1).

        A plan not known (nan) counts as steady, below the band.
        """
        change = abs(planned) - abs(planned_before)
        motion = 0
        if change >= self.steady_change:
            motion = 1
        elif change <= -self.steady_change:
            motion = 2
        band = 1 if abs(planned) >= self.high_speed else 0
        return 2 * motion + band

    def of(self, planned_before: float, planned: float) -> int:
        """The condition (its bit) of a step planned omega*(k) -> omega*(k+1)."""
        return 1 << self.index(planned_before, planned)


class Debouncer:
    """m-of-n raise, n-informative-passes clear; keeps the window's minimum value (eq. 19's min).

    The window is a ring of the last ``window`` judged steps (failed, value,
    condition), overwritten in place: nothing is allocated per step.
    """

    def __init__(self, settings: DecisionSettings):
        self.settings = settings
        self.active = False
        self._size: int = settings.window
        self._raise_count: int = settings.raise_count
        self._clear_count: int = settings.clear_count
        self._failed: list[bool] = [False] * self._size
        self._values: list[float] = [math.nan] * self._size
        self._conditions: list[int] = [0] * self._size
        self._failed_conditions = 0  # while active: the conditions its failures showed in; 0 none seen
        self._next = 0  # the ring's slot for the next judged step: the oldest once the ring is full
        self._filled = 0
        self._failures = 0
        self._evidence = 0  # while active: informative passes since the last confirming failure

    def reset(self) -> None:
        """Forget the window (after a gap); an active fault stays active, with the conditions it failed in."""
        self._next = self._filled = self._failures = self._evidence = 0

    def _forgive(self) -> None:
        """Mark the window's failures passed: they were judged with the fault they raised."""
        failed = self._failed
        for i in range(self._size):
            failed[i] = False
        self._failures = 0

    def _window_failed_conditions(self) -> int:
        """The conditions of the window's failures, OR-ed."""
        known = 0
        for i in range(self._filled):
            if self._failed[i]:
                known |= self._conditions[i]
        return known

    def informative(self, condition: int) -> bool:
        """Whether a pass of ``condition`` is evidence that the active fault is gone."""
        known = self._failed_conditions
        return (condition & known) != 0 if known else condition != 0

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
        condition = judgement.condition
        self._conditions[slot] = condition
        self._next = slot + 1 if slot + 1 < self._size else 0
        if passed:
            if self.active and self.informative(condition):  # a pass where the fault could not show is no evidence
                self._evidence += 1
        else:
            self._failures += 1
            if self._failures >= self._raise_count:  # the raise rule holds: the fault is there
                if not self.active:
                    self.active = True
                    self._evidence = 0
                    self._failed_conditions = self._window_failed_conditions()
                    return Transition.RAISE
                self._evidence = 0
                self._failed_conditions |= condition
        if self.active and self._evidence >= self._clear_count:
            self.active = False
            self._failed_conditions = 0
            self._forgive()
            return Transition.CLEAR
        return None
