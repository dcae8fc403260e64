"""The drive's technical limits (current, voltage, speed), which bound the linearised model."""

from __future__ import annotations

import math
from math import isnan
from typing import Final

from ..decision import FaultKind, Judgement, PlanConditions
from ..profile import DriveProfile
from ..sample import Sample
from . import Detector

INVALID: Final = Judgement(None, math.nan, "invalid")


class LimitDetector(Detector):
    """Fails a step where |I|, |U| or |omega| exceeds its limit; the value is the largest |x|/limit.

    A reading counts as beyond the limit only when it is beyond it by more
    than its channel's accuracy h (eq. 8): a drive working at its current
    limit reads up to (1 + h) times it, and that is no fault.  Each judgement
    carries the plan's condition (``PlanConditions``): a current beyond its
    limit in the ramps is not undone by a cruise within it.
    """

    kind = FaultKind.LIMIT_EXCEEDED

    def __init__(self, profile: DriveProfile):
        lim, h = profile.limits, profile.accuracy
        self._inverse = (1.0 / (lim.current * (1.0 + h.current)), 1.0 / lim.voltage,
                         1.0 / (lim.speed * (1.0 + h.speed)))
        self._conditions = PlanConditions(profile)
        self._planned_before = math.nan  # omega*(k), from the step before; nan after a gap

    def judge(self, sample: Sample) -> Judgement:
        i, u, w = self._inverse
        planned, before = sample.planned_speed, self._planned_before
        self._planned_before = planned
        current, speed = abs(sample.current) * i, abs(sample.speed) * w
        if isnan(current) or isnan(speed):
            return INVALID
        worst = max(current, speed)
        voltage = sample.voltage  # nan where the layout carries none
        if not isnan(voltage):
            worst = max(worst, abs(voltage) * u)
        return Judgement(worst <= 1.0, worst, "", self._conditions.of(planned if isnan(before) else before, planned))

    def threshold(self) -> float:
        """1: a step fails where a reading is beyond its limit (with the channel's accuracy)."""
        return 1.0

    def reset(self) -> None:
        """Each step stands alone but for the plan's condition, which needs the step before."""
        self._planned_before = math.nan
