"""A change of the winding resistance R or of the flux kE = kM, against the drive's own recent values.

Judged once per window of the electrical estimate (``core.parameters``) in
which it learnt (excited motion); not judged otherwise ("not excited"), so a
change seen in motion stays raised through a cruise or a dwell and clears
only after enough excited windows show the parameter back at its level.
The value is the relative change (0.23 for +23 %).
"""

from __future__ import annotations

import math
from typing import ClassVar, Final

from ..decision import FaultKind, Judgement
from ..parameters import CHANGE_SIGMAS, KE_INDEX, R_INDEX, SETTLED_SIGMAS, ElectricalEstimate
from ..sample import Sample
from . import Detector

NOT_EXCITED: Final = Judgement(None, math.nan, "not excited")


class ParameterChangeDetector(Detector):
    """Judges parameter ``index`` of ``estimate``, which the diagnosis updates before the detectors."""

    index: ClassVar[int]

    def __init__(self, estimate: ElectricalEstimate):
        self._estimate = estimate

    def judge(self, sample: Sample) -> Judgement:
        e = self._estimate
        if not e.fresh:
            return NOT_EXCITED
        z = e.z[self.index]
        if math.isnan(z):
            return NOT_EXCITED
        bound = SETTLED_SIGMAS if e.changing else CHANGE_SIGMAS  # the estimate's hysteresis
        return Judgement(abs(z) <= bound, e.relative[self.index], "")

    def reset(self) -> None:
        """The estimate itself restarts its window after a gap; its fits keep what they learnt."""

    def cause(self) -> str:
        e, i = self._estimate, self.index
        name, unit = ("R", "ohm") if i == R_INDEX else ("kE = kM", "V*s/rad")
        return (f"{name} {e.relative[i] * 100:+.0f} % +- {2.0 * e.standard_error(i) * 100:.2g} % "
                f"(2 sigma; {e.level[i]:.4g} -> {e.fast.theta[i]:.4g} {unit})")


class ResistanceChangeDetector(ParameterChangeDetector):
    kind = FaultKind.RESISTANCE
    index = R_INDEX


class FluxChangeDetector(ParameterChangeDetector):
    kind = FaultKind.FLUX
    index = KE_INDEX
