"""The readings against the drive's model: a windowed chi-square test of the state estimator's innovations.

Where the drive is its model within the tolerance bands and the channels
keep the accuracy of eq. 8, the estimator's normalised innovations (one per
channel and step, independent, sequential updates) are at most N(0, 1),
so their squares summed over the last ``WINDOW`` steps are at most
chi-square with 3 * WINDOW degrees of freedom.  A step fails when the sum
exceeds that distribution's upper ``FALSE_ALARM`` quantile (Wilson-Hilferty):
a window of a serviceable drive fails with probability below 1e-9, whatever
the profile, so the threshold follows from the noise model and the bands, not
from the example drives.  The value reported is the sum over the threshold
(> 1 fails).  What it sees: a reading that leaves the model (a sensor's gain,
offset, a stuck or dropped reading) and a drive that leaves it (a jam, a
parameter far outside the bands); it does not say which.

Each judgement carries a plan condition (``PlanConditions``: the plan's
motion and speed octave, as eq. 19's): the one whose steps carry the
largest share of the window's sum.  A mismatch seen only
while the drive accelerates (an overload, a larger inertia) fails the
windows of the ramps, and those that reach 50 steps into the cruise after
them are still the ramp's failures; a window of cruise that fits the model
is no evidence that the mismatch of the ramps is gone.  Nor is a window at
another speed: a reading's gain fault errs in proportion to what it reads
(a speed gain fails every window at cruise and passes nine in ten at a feed
a fifth as fast), an offset shows at rest, where the reading should be 0,
and drowns in the model's tolerances at speed.

A pass after a failure, the plan's condition the same since, is not judged
afresh (``Judgement.afresh``: it counts in its condition's share of failures
and is no evidence that the fault is gone) while the load estimate M^ has not
come back to where it was before the failure (at the oldest step of the
window that failed first).  The state
estimator absorbs a mismatch that stays as a load (a jam's torque within a
few steps, its random walk being LOAD_STEP_SHARE of the stall torque a step):
the windows after it fit the model again with M^ elsewhere, and are no
evidence that the jam is gone; once it is gone, the filter gives the load
back, and M^ within LOAD_RETURN_SIGMAS of its level before (the two
estimates' variances added) ends the stretch of the failure.  A stretch is
the run of judgements of one condition; a change of condition, a window that
starts afresh, or the load's return ends it.  A mismatch the filter does not
take for a load (the drift of a position gain fault at a feed, within its
process noise) leaves M^ where it was, and its passes are judged afresh.
"""

from __future__ import annotations

import math
from math import fsum, sqrt
from typing import Final

from ..decision import FaultKind, Judgement, PlanConditions
from ..estimator import StateEstimator
from ..profile import DriveProfile
from ..sample import Sample, finite
from . import Detector

WINDOW: Final = 50  # steps whose squared innovations are summed
FALSE_ALARM_SIGMAS: Final = 6.0  # the quantile: a standard normal exceeds 6 with probability 1e-9
CHANNELS: Final = 3
LOAD_RETURN_SIGMAS: Final = 3.0  # M^ this close to its level before a failure: the load is back

UNESTIMATED: Final = Judgement(None, math.nan, "not estimated")
FILLING: Final = Judgement(None, math.nan, "filling")


def chi_square_quantile(dof: int, sigmas: float) -> float:
    """The chi-square quantile with ``dof`` degrees of freedom at the normal quantile ``sigmas`` (Wilson-Hilferty)."""
    a = 2.0 / (9.0 * dof)
    return dof * (1.0 - a + sigmas * sqrt(a)) ** 3


class ResidualDetector(Detector):
    kind = FaultKind.RESIDUAL

    def __init__(self, profile: DriveProfile, estimator: StateEstimator):
        self._estimator = estimator
        self._inverse_threshold = 1.0 / chi_square_quantile(CHANNELS * WINDOW, FALSE_ALARM_SIGMAS)
        self._ring: list[float] = [0.0] * WINDOW
        self._conditions = PlanConditions(profile)
        self._condition_count = self._conditions.count
        self._ring_conditions: list[int] = [0] * WINDOW  # each step's plan condition (bit number)
        self._condition_sums: list[float] = [0.0] * self._condition_count  # the window's sum, by plan condition
        self._failed_in = -1  # the condition (bit number) of the stretch in which the last failure came; -1 none
        # M^ and its variance at each step of the window: the oldest, at a first failure, is the level before it
        self._ring_loads: list[float] = [math.nan] * WINDOW
        self._ring_load_variances: list[float] = [math.nan] * WINDOW
        self._load_before = self._load_variance_before = math.nan
        self._heaviest = 0  # the condition whose steps carry the largest share of the window's sum
        self.reset()

    def reset(self) -> None:
        self._next = self._count = self._since_resum = 0
        self._sum = 0.0
        self._failed_in = -1
        self._heaviest = 0
        self._load_before = self._load_variance_before = math.nan
        self._planned_before = math.nan  # omega*(k), from the step before
        sums = self._condition_sums
        for c in range(self._condition_count):
            sums[c] = 0.0

    def judge(self, sample: Sample) -> Judgement:
        planned, before = sample.planned_speed, self._planned_before
        self._planned_before = planned
        e = self._estimator
        step = e.nu_current * e.nu_current + e.nu_speed * e.nu_speed + e.nu_position * e.nu_position
        if not (e.valid and finite(step)):  # a channel missing this step: the window starts afresh
            self.reset()
            return UNESTIMATED
        ring, slot, conditions, sums = self._ring, self._next, self._ring_conditions, self._condition_sums
        condition = self._conditions.index(planned if math.isnan(before) else before, planned)
        heaviest, lightened = self._heaviest, False
        if self._count == WINDOW:
            self._sum -= ring[slot]
            old = conditions[slot]
            sums[old] = sums[old] - ring[slot]
            lightened = old == heaviest
        else:
            self._count += 1
        ring[slot], conditions[slot] = step, condition
        load, variance = e.load, e.load_variance
        self._ring_loads[slot], self._ring_load_variances[slot] = load, variance
        self._sum += step
        sums[condition] = sums[condition] + step
        self._next = slot + 1 if slot + 1 < WINDOW else 0
        # the heaviest kept step by step: only one that lost a step and holds no more than half may have been
        # passed by another, and only then are the conditions looked through
        if sums[condition] > sums[heaviest]:
            heaviest = condition
        if lightened and 2.0 * sums[heaviest] <= self._sum:
            heaviest = self._heaviest_condition()
        self._since_resum += 1
        if self._since_resum >= WINDOW:  # running sums drift: add them up afresh now and then
            self._resum()
            heaviest = self._heaviest_condition()
        self._heaviest = heaviest
        if self._count < WINDOW:
            return FILLING
        value = self._sum * self._inverse_threshold
        if heaviest != self._failed_in:  # a stretch of another condition
            self._failed_in = -1
        if value > 1.0:
            if self._failed_in < 0:  # the stretch's first failure: M^ at the window's oldest step, before it
                oldest = self._next
                self._load_before = self._ring_loads[oldest]
                self._load_variance_before = self._ring_load_variances[oldest]
            self._failed_in = heaviest
            return Judgement(False, value, "", 1 << heaviest)
        if self._failed_in >= 0:
            moved = load - self._load_before
            # with no level before the failure (nan), the comparison is false: the stretch is not held
            if moved * moved > LOAD_RETURN_SIGMAS * LOAD_RETURN_SIGMAS * (variance + self._load_variance_before):
                return Judgement(True, value, "after a failure", 1 << heaviest, False)
            self._failed_in = -1
        return Judgement(True, value, "", 1 << heaviest)

    def _resum(self) -> None:
        ring, conditions, sums = self._ring, self._ring_conditions, self._condition_sums
        self._sum = fsum(ring[:self._count])
        # the steps parted by condition in one pass, not one pass per condition
        parts: list[list[float]] = [[] for _ in range(self._condition_count)]
        for i in range(self._count):
            parts[conditions[i]].append(ring[i])
        for c in range(self._condition_count):
            sums[c] = fsum(parts[c])
        self._since_resum = 0

    def _heaviest_condition(self) -> int:
        """The plan condition whose steps carry the largest share of the window's sum."""
        sums = self._condition_sums
        best = 0
        for c in range(1, self._condition_count):
            if sums[c] > sums[best]:
                best = c
        return best
