"""The cause kinds (7-14): each raises while the isolation (``core.isolation``) names its kind.

Judged only on a step that brought evidence (an estimate learnt in excited
motion, or the measuring-system symptom was judged); not judged otherwise
("not excited"), so a cause seen in motion stays raised through a cruise or
a dwell and clears only after enough evidence shows it gone.  A step with
evidence fails for the named kind and passes for every other.  Each
judgement carries the plan's condition (``PlanConditions``, the isolation's
of the step: one for the eight kinds): an overload is
a load beyond what the drive may carry, and the load is the operation's
(a cutting force at the feed): the estimate within the allowed load at a
rapid without it is no evidence that the overload of the feed is gone.  A
pass is evidence only where the isolation names no cause: the estimates
are back at the drive's level.  Where it names another cause the estimates
still moved (its revision of a first guess, the speed and the angle told
apart step by step by the innovations): a pass of condition 0, no evidence
either way for this kind.  The value
is the named change (docs/signatures.md: a relative change, 0.23 for +23 %;
a current offset in A; a load in N*m); ``cause()`` says it in words with
its uncertainty.
"""

from __future__ import annotations

import math
from typing import ClassVar, Final

from ..decision import FaultKind, Judgement
from ..isolation import Isolation
from ..parameters import drive_parameters
from ..sample import Sample
from . import Detector

NO_EVIDENCE: Final = Judgement(None, math.nan, "not excited")


class CauseDetector(Detector):
    """Judges whether ``isolation`` names this detector's kind; the diagnosis updates it before.

    ``estimates()`` holds the parameter its kind is about (``parameter``, one
    of ``drive_parameters``), as the fast fits have it, nan until that fit
    has a level: what the live view shows as the drive's drift within its
    bands, and the trace draws.
    """

    parameter: ClassVar[str] = ""

    def __init__(self, isolation: Isolation):
        self._isolation = isolation

    def judge(self, sample: Sample) -> Judgement:
        iso = self._isolation
        if not iso.fresh:
            return NO_EVIDENCE
        named = iso.named
        if named is not None and named != self.kind:
            return Judgement(True, math.nan, "another cause", 0)
        if named == self.kind:
            return Judgement(False, iso.size, "", iso.condition)
        return Judgement(True, math.nan, "", iso.condition)

    def reset(self) -> None:
        """The estimates restart their windows after a gap; what they learnt stays."""

    def cause(self) -> str:
        return self._isolation.cause()

    def estimates(self) -> dict[str, float]:
        name = self.parameter
        if not name:
            return {}
        iso = self._isolation
        electrical, mechanical = iso.electrical, iso.mechanical
        settled = electrical.settled and (name in ("R", "kE") or mechanical.settled)
        return {name: drive_parameters(electrical, mechanical)[name] if settled else math.nan}


class ResistanceChangeDetector(CauseDetector):
    kind = FaultKind.RESISTANCE
    parameter = "R"


class FluxChangeDetector(CauseDetector):
    kind = FaultKind.FLUX
    parameter = "kE"


class FrictionChangeDetector(CauseDetector):
    kind = FaultKind.FRICTION
    parameter = "kfr"


class InertiaChangeDetector(CauseDetector):
    kind = FaultKind.INERTIA
    parameter = "J"


class LoadDetector(CauseDetector):
    kind = FaultKind.LOAD
    parameter = "M"


class CurrentSensorDetector(CauseDetector):
    kind = FaultKind.CURRENT_SENSOR


class SpeedSensorDetector(CauseDetector):
    kind = FaultKind.SPEED_SENSOR


class PositionSensorDetector(CauseDetector):
    kind = FaultKind.POSITION_SENSOR


CAUSE_DETECTORS: Final = (ResistanceChangeDetector, FluxChangeDetector, FrictionChangeDetector,
                          InertiaChangeDetector, LoadDetector, CurrentSensorDetector, SpeedSensorDetector,
                          PositionSensorDetector)
