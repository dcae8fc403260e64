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
"""

from __future__ import annotations

import math
from math import fsum, sqrt
from typing import Final

from ..decision import FaultKind, Judgement
from ..estimator import StateEstimator
from ..profile import DriveProfile
from ..sample import Sample, finite
from . import Detector

WINDOW: Final = 50  # steps whose squared innovations are summed
FALSE_ALARM_SIGMAS: Final = 6.0  # the quantile: a standard normal exceeds 6 with probability 1e-9
CHANNELS: Final = 3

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
        self.reset()

    def reset(self) -> None:
        self._next = self._count = self._since_resum = 0
        self._sum = 0.0

    def judge(self, sample: Sample) -> Judgement:
        e = self._estimator
        step = e.nu_current * e.nu_current + e.nu_speed * e.nu_speed + e.nu_position * e.nu_position
        if not (e.valid and finite(step)):  # a channel missing this step: the window starts afresh
            self.reset()
            return UNESTIMATED
        ring, slot = self._ring, self._next
        if self._count == WINDOW:
            self._sum -= ring[slot]
        else:
            self._count += 1
        ring[slot] = step
        self._sum += step
        self._next = slot + 1 if slot + 1 < WINDOW else 0
        self._since_resum += 1
        if self._since_resum >= WINDOW:  # a running sum drifts: add it up afresh now and then
            self._sum = fsum(ring[:self._count])
            self._since_resum = 0
        if self._count < WINDOW:
            return FILLING
        value = self._sum * self._inverse_threshold
        return Judgement(value <= 1.0, value, "")
