"""Eq. 19 as a detector: det(A~_k)^n * det C > gamma for each judged step.

Each judgement carries the plan's condition (``eq19_conditions``: its motion
and speed octave): eq. 19 sees a drive that does not follow its plan, and
what the plan asked (to speed up, to hold, to slow down, and how fast) is
where a failure showed and where a pass is evidence that the fault is gone.
The speed octave too: eq. 19 reads the ratio omega*(k+1)/omega^(k), in which
a deviation of the drive from its plan (a lag under an overload, an offset
of the speed reading) weighs in inverse proportion to the speed: a speed
offset fails half the ramps' steps below a quarter of the nominal speed and
few above half of it, and those few passes above are no evidence that it is
gone.  A stalled step (a drive commanded to move that does not: a jam that
holds it, a speed reading lost) is a failure of every condition
(``ANY_CONDITION``): a stalled drive would stall in any motion the plan
asks, and one that follows its plan anywhere has shown that it moves again.
"""

from __future__ import annotations

from typing import Final

from ..criterion import Criterion, Verdict
from ..decision import ANY_CONDITION, FaultKind, Judgement, PlanConditions
from ..estimator import StateEstimator
from ..profile import DriveProfile
from ..sample import Sample
from . import Detector

REASONS: Final = tuple(v.name.lower() for v in Verdict)  # by Verdict value: a tuple index, cheaper per step than a dict
_JUDGED: Final = tuple(v.judged for v in Verdict)
_STALLED: Final = Verdict.STALLED


def eq19_conditions(profile: DriveProfile) -> PlanConditions:
    """The plan's conditions eq. 19's judgements carry (``core.judging`` gives whole runs the same)."""
    return PlanConditions(profile)


class IdentifiabilityDetector(Detector):
    """omega^(k) is the state estimator's estimate where the profile says so and the estimator has one
    for the step; the speed reading otherwise (no voltage, the estimator (re)starting)."""

    kind = FaultKind.UNIDENTIFIABLE

    def __init__(self, profile: DriveProfile, estimator: StateEstimator | None = None):
        self.criterion = Criterion.from_profile(profile)
        self._gamma = self.criterion.gamma
        self._planned_before: float | None = None  # omega*(k), from the step before
        self._estimator = estimator if profile.judges_estimate else None
        self._conditions = eq19_conditions(profile)

    def judge(self, sample: Sample) -> Judgement:
        planned = sample.planned_speed
        speed = sample.speed
        estimator = self._estimator
        if estimator is not None and estimator.valid:
            speed = estimator.speed
        before = self._planned_before
        verdict, value = self.criterion.evaluate(speed, planned, before)
        self._planned_before = planned
        if not _JUDGED[verdict]:
            return Judgement(None, value, REASONS[verdict])
        if verdict is _STALLED:
            return Judgement(False, value, REASONS[verdict], ANY_CONDITION)
        condition = self._conditions.of(planned if before is None else before, planned)
        return Judgement(value > self._gamma, value, REASONS[verdict], condition)

    def threshold(self) -> float:
        """gamma: a judged step passes above it."""
        return self._gamma

    def reset(self) -> None:
        """After a gap the previous step's plan is unknown."""
        self._planned_before = None
