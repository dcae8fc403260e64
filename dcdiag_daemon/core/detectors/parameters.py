"""The cause kinds (7-14): each raises while the isolation (``core.isolation``) names its kind.

Judged only on a step that brought evidence (an estimate learnt in excited
motion, or the measuring-system symptom was judged); not judged otherwise
("not excited"), so a cause seen in motion stays raised through a cruise or
a dwell and clears only after enough evidence shows it gone.  A step with
evidence fails for the named kind and passes for every other.  The value
is the named change (docs/signatures.md: a relative change, 0.23 for +23 %;
a current offset in A; a load in N*m); ``cause()`` says it in words with
its uncertainty.
"""

from __future__ import annotations

import math
from typing import Final

from ..decision import FaultKind, Judgement
from ..isolation import Isolation
from ..sample import Sample
from . import Detector

NO_EVIDENCE: Final = Judgement(None, math.nan, "not excited")


class CauseDetector(Detector):
    """Judges whether ``isolation`` names this detector's kind; the diagnosis updates it before."""

    def __init__(self, isolation: Isolation):
        self._isolation = isolation

    def judge(self, sample: Sample) -> Judgement:
        iso = self._isolation
        if not iso.fresh:
            return NO_EVIDENCE
        if iso.named == self.kind:
            return Judgement(False, iso.size, "")
        return Judgement(True, math.nan, "")

    def reset(self) -> None:
        """The estimates restart their windows after a gap; what they learnt stays."""

    def cause(self) -> str:
        return self._isolation.cause()


class ResistanceChangeDetector(CauseDetector):
    kind = FaultKind.RESISTANCE


class FluxChangeDetector(CauseDetector):
    kind = FaultKind.FLUX


class FrictionChangeDetector(CauseDetector):
    kind = FaultKind.FRICTION


class InertiaChangeDetector(CauseDetector):
    kind = FaultKind.INERTIA


class LoadDetector(CauseDetector):
    kind = FaultKind.LOAD


class CurrentSensorDetector(CauseDetector):
    kind = FaultKind.CURRENT_SENSOR


class SpeedSensorDetector(CauseDetector):
    kind = FaultKind.SPEED_SENSOR


class PositionSensorDetector(CauseDetector):
    kind = FaultKind.POSITION_SENSOR


CAUSE_DETECTORS: Final = (ResistanceChangeDetector, FluxChangeDetector, FrictionChangeDetector,
                          InertiaChangeDetector, LoadDetector, CurrentSensorDetector, SpeedSensorDetector,
                          PositionSensorDetector)
