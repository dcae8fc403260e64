"""Turning per-step judgements into faults: debounce and hysteresis.

A detector judges each step: passed, failed, or not judged (standstill,
reversal, invalid input).  A ``Debouncer`` raises a fault when at least
``raise_count`` of the last ``window`` judged steps failed, and clears it only
on evidence that it is gone (below); a clear forgives the failures still in
the window, so a new raise needs ``raise_count`` failing steps after it (with
``clear_count`` below ``window`` they would otherwise raise the fault again at
the next step).  Steps that are not judged change nothing: a fault raised
before the drive came to rest stays raised until the drive shows, by moving,
that it is well again.

A fault clears only on evidence that it is gone, gathered where it would
show.  Each judgement names the operating condition of its step as one bit
of an int (``condition``; the detector says which: for eq. 19, the
residual, the limits and the cause kinds the plan's direction, motion and
speed octave, ``PlanConditions``; for the measuring system the direction
and quarter of the nominal speed the angle moved at).  What a pass in a
condition proves depends on how the fault showed there while it was held:
an overload that
fails every step of the ramps' slowest octave proves itself gone by passing
there, and a speed-gain fault that fails 1 step in 10 at the feed speed (the
window still holding the ramp before it) proves little by passing at the
feed, where it passes nine times in ten while it is there.  So the debouncer
counts, per condition c, the judged steps and the failures since the window
that raised the fault, and weighs each pass by f_c, the share of c's steps
that failed so far: the evidence is the number of failures the fault, had it
stayed, would have been expected to show in the passes since the last
failure that *confirmed* it, and the fault clears when that reaches
``clear_count``.  In a condition where the fault failed every step this is
the plain count of ``clear_count`` passes; a condition it never failed in (a
cruise, for a fault of the ramps) is no evidence; and the passes count in
the share they are weighed by, so that a fault that fails the first steps of
each stretch of a condition and passes the rest (a larger inertia settling
into the feed after its ramp) shows there in the share it fails, not in the
share of its failures alone.  The bound: a fault gone after failing F_c of
J_c judged steps of c clears within J_c (e^(clear_count / F_c) - 1) passes of
c, about clear_count where it failed every step of a long stretch (221 after
1000 failures, 344 after 200), 1.7 J_c where it failed clear_count of them;
a fault that failed c only a few times needs other conditions' evidence, and
on a plan that never returns to a condition the fault failed in, it does not
clear: a fault seen only in ramps of a drive that stops ramping stays
raised.

A failure *confirms* the fault where the window then holds ``raise_count``
failures (the rule that raised it); a lone failure, as a serviceable drive
shows now and then (eq. 19 at the start of each ramp), is not evidence that
the fault is still there and does not undo the evidence that it is gone
(it counts in f_c).  A pass of condition 0 is evidence of nothing, and not
counted in the shares: a frozen reading agrees with anything that stands
still; a cause detector's step on which another cause is named.  A pass
not judged ``afresh`` (a residual window that passes after a failure in the
same stretch of the plan, the mismatch absorbed by the state estimator, not
gone) counts in its condition's share as a failure, and is no evidence.
A judgement of several bits counts in each; ``ANY_CONDITION`` (every bit,
the default) in all: that of a detector that tells none, and eq. 19's of a
drive commanded to move that does not (stalled), which any motion of the
plan would show again, so that a pass in any condition is evidence that the
stall is over.  A fault active without a failure seen (carried over a
restart) counts every pass of a condition other than 0 as one.  A gap in
the steps forgets the window, not the counts nor the evidence.
"""

from __future__ import annotations

import math
from enum import Enum, IntEnum
from typing import Final

from .profile import DecisionSettings, DriveProfile

ANY_CONDITION: Final = -1
"""Every bit set: a judgement of every condition (a detector that tells none; a drive stalled, which
any motion of the plan would show)."""
CONDITION_BITS: Final = 62
"""Bits a condition may use (0 to 61): an int of them stays a machine word where compiled (setup.py)."""

STEADY_SHARE: Final = 0.05
"""The plan counts as steady while it changes by less than this share of the nominal motor's
current-limited acceleration kM*I_max/J: the torque it asks for acceleration is then within the
share of the stall torque that friction and load take anyway."""
MOTIONS: Final = 3
"""The plan's motions ``PlanConditions`` tells apart: steady, speeding up, slowing down."""
DIRECTIONS: Final = 2
"""The plan's directions ``PlanConditions`` tells apart: forwards (omega* >= 0) and backwards."""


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

    ``afresh`` False: a pass that the detector's memory ties to an earlier
    failure (a residual window after a failure in the same stretch of the
    plan): it counts in its condition's share as a step that showed the
    fault, and is no evidence that the fault is gone.

    A plain class, as ``Sample`` is and for the same reason: every detector
    makes one a step.
    """

    def __init__(self, passed: bool | None, value: float, reason: str = "", condition: int = ANY_CONDITION,
                 afresh: bool = True):
        self.passed = passed
        self.value = value
        self.reason = reason
        self.condition = condition
        self.afresh = afresh

    def __repr__(self) -> str:
        return (f"Judgement(passed={self.passed!r}, value={self.value!r}, reason={self.reason!r}, "
                f"condition={self.condition!r}, afresh={self.afresh!r})")


class PlanConditions:
    """A step's operating condition from the drive's plan: its direction, motion and speed octave, one bit.

    Direction 0 forwards (omega*(k+1) >= 0), 1 backwards.  Motion 0 steady,
    1 speeding up (|omega*| rising), 2 slowing down.  The speed band of
    |omega*(k+1)|: band 0 at or above half the nominal speed, band b an
    octave below band b - 1 (nominal / 2^(b+1) to nominal / 2^b), down to
    omega_min; the last band below omega_min (the plan at rest).  The bit is
    ``((direction * MOTIONS) + motion) * bands + band``.  What the plan asks
    decides what a step can show of the drive: the torque of an acceleration
    (an overload, a larger inertia, a drive that lags) shows only while the
    plan changes, a speed limit only at speed, an offset of a reading at
    rest.  How much a fault shows depends on the speed as a power of it: a
    reading's gain fault errs in proportion to the speed, a constant
    deviation (an offset, a lag of the drive) weighs in eq. 19's ratio
    omega*/omega^ and against the model's tolerances in inverse proportion to
    it, the state estimator's uncertainty grows with it; within an octave
    such a visibility changes by at most a factor of 2 to the power, across
    the range of a cnc cycle by hundreds: a pass at cruise is no evidence
    against a deviation seen at a feed a fifth as fast.  And on the
    direction: an offset of the speed reading makes a drive that runs
    forwards look ahead of its plan and one that runs backwards look behind
    it, as gravity on a vertical axis loads one direction; a pass forwards
    is no evidence against a fault seen backwards.  The same numbers are
    what ``core.judging`` gives whole runs.
    """

    def __init__(self, profile: DriveProfile):
        m = profile.motor
        self.steady_change = STEADY_SHARE * m.kM * profile.limits.current / m.J * profile.step
        """The change of |omega*| per step below which the plan is steady (rad/s)."""
        edges = []
        edge = 0.5 * profile.nominal_speed
        while edge > profile.omega_min:
            edges.append(edge)
            edge *= 0.5
        edges.append(profile.omega_min)
        self.edges: list[float] = edges
        """The bands' lower edges (rad/s), falling: band b holds edges[b] <= |omega*| < edges[b - 1]."""
        self.bands = len(edges) + 1
        self.count = DIRECTIONS * MOTIONS * self.bands
        """Bits the conditions use: 0 to count - 1."""
        if self.count > CONDITION_BITS:
            raise ValueError(f"{self.bands} speed bands from the nominal speed {profile.nominal_speed} to "
                             f"omega_min {profile.omega_min}: more conditions than {CONDITION_BITS} bits")

    def index(self, planned_before: float, planned: float) -> int:
        """The condition's bit number (0 to count - 1) of a step planned omega*(k) -> omega*(k+1).

        A plan not known (nan) counts as steady, at rest, forwards.
        """
        change = abs(planned) - abs(planned_before)
        motion = 0
        if change >= self.steady_change:
            motion = 1
        elif change <= -self.steady_change:
            motion = 2
        speed = abs(planned)
        band = 0
        for edge in self.edges:
            if speed >= edge:
                break
            band += 1
        direction = 1 if planned < 0.0 else 0
        return (direction * MOTIONS + motion) * self.bands + band

    def of(self, planned_before: float, planned: float) -> int:
        """The condition (its bit) of a step planned omega*(k) -> omega*(k+1)."""
        return 1 << self.index(planned_before, planned)


class Debouncer:
    """m-of-n raise, clear on ``clear_count`` expected failures not seen; keeps the window's minimum value
    (eq. 19's min).

    The window is a ring of the last ``window`` judged steps (failed, value,
    condition), overwritten in place; the per-condition counts are lists of
    fixed size: nothing is allocated per step.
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
        self._next = 0  # the ring's slot for the next judged step: the oldest once the ring is full
        self._filled = 0
        self._failures = 0
        # while active, per condition class: the judged steps since the raise window began, and their failures
        self._held: list[int] = [0] * CONDITION_BITS
        self._shown: list[int] = [0] * CONDITION_BITS
        self._failure_seen = False  # while active: a failure counted (not so for a fault carried over)
        self._evidence = 0.0  # while active: the failures expected, and not seen, since the last confirming one

    def reset(self) -> None:
        """Forget the window (after a gap); an active fault stays active, with what it showed where and the
        evidence gathered that it is gone: a gap is neither."""
        self._next = self._filled = self._failures = 0

    def _forgive(self) -> None:
        """Mark the window's failures passed, and forget the fault's counts: the fault they showed is gone."""
        failed = self._failed
        for i in range(self._size):
            failed[i] = False
        self._failures = 0
        held, shown = self._held, self._shown
        for c in range(CONDITION_BITS):
            held[c] = shown[c] = 0
        self._failure_seen = False
        self._evidence = 0.0

    def _note(self, condition: int, failed: bool) -> None:
        """A judged step while active, in the counts of each condition (bit) it names."""
        if condition == 0:
            return
        held, shown = self._held, self._shown
        if condition > 0 and condition & (condition - 1) == 0:  # one bit: the detectors' own case
            c = condition.bit_length() - 1
            held[c] += 1
            if failed:
                shown[c] += 1
        else:
            for c in range(CONDITION_BITS):
                if (condition >> c) & 1:
                    held[c] += 1
                    if failed:
                        shown[c] += 1
        if failed:
            self._failure_seen = True

    def weight(self, condition: int) -> float:
        """What a pass of ``condition`` is worth as evidence that the active fault is gone: the share of
        the judged steps of its condition that failed while the fault was held, so far (0 where none was
        judged; of several conditions, the largest); a fault held without a failure seen (carried over)
        counts any pass but one of condition 0 as 1."""
        if condition == 0:
            return 0.0
        if not self._failure_seen:
            return 1.0
        held, shown = self._held, self._shown
        if condition > 0 and condition & (condition - 1) == 0:
            c = condition.bit_length() - 1
            return shown[c] / held[c] if held[c] else 0.0
        best = 0.0
        for c in range(CONDITION_BITS):
            if (condition >> c) & 1 and held[c]:
                best = max(best, shown[c] / held[c])
        return best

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
            if self.active:
                if judgement.afresh:
                    self._evidence += self.weight(condition)  # before its own step counts in the shares
                    self._note(condition, False)
                else:  # the fault held, absorbed: a step that shows it
                    self._note(condition, True)
        else:
            self._failures += 1
            if self.active:
                self._note(condition, True)
            if self._failures >= self._raise_count:  # the raise rule holds: the fault is there
                self._evidence = 0.0
                if not self.active:
                    self.active = True
                    for i in range(self._filled):  # the window that raised it: judged with the fault
                        self._note(self._conditions[i], self._failed[i])
                    return Transition.RAISE
        if self.active and self._evidence >= self._clear_count:
            self.active = False
            self._forgive()
            return Transition.CLEAR
        return None
