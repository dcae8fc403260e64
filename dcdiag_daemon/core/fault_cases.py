"""The faulty space of a calibration: the fault catalogue's faults at graded severities.

Each case lies outside the serviceable bands (``core.profile.Tolerances``),
so that a gamma placed between the two spaces has something to separate.
"""

from __future__ import annotations

from dataclasses import dataclass

from .faults import Fault
from .profile import DriveProfile


@dataclass(frozen=True)
class FaultCase:
    """One fault kind at one severity, as the catalogue (``core.faults``) spells it."""

    kind: str
    severity: float | None = None
    label: str = ""

    def fault(self, start: float) -> Fault:
        return Fault(self.kind, self.severity, start)

    @property
    def name(self) -> str:
        return self.label or self.fault(0.0).describe().split("@")[0]


def default_fault_cases(profile: DriveProfile) -> list[FaultCase]:
    """The graded faults, each outside the serviceable bands of ``Tolerances``.

    Jam torques are shares of the stall torque kM * I_max; speed offsets are
    shares of the nominal speed.
    """
    stall = profile.motor.kM * profile.limits.current
    w = profile.nominal_speed
    cases = [FaultCase("resistance", f) for f in (1.3, 1.6, 2.0)]
    cases += [FaultCase("shorted-turns", 0.8)]
    cases += [FaultCase("demagnetisation", f) for f in (0.7, 0.4)]
    cases += [FaultCase("friction", f) for f in (3.0, 10.0)]
    cases += [FaultCase("inertia", f) for f in (2.0, 5.0)]
    cases += [FaultCase("lost-load", 0.5)]
    cases += [FaultCase("jam", round(s * stall, 6), f"jam {s:g} kM*I_max ({s * stall:.3g} Nm)")
              for s in (0.5, 1.0, 1.5)]
    cases += [FaultCase("speed-sensor:gain", f) for f in (0.5, 0.8)]
    cases += [FaultCase("speed-sensor:offset", round(s * w, 6), f"speed-sensor:offset {s:+g} w_nom ({s * w:+.3g} rad/s)")
              for s in (0.1, -0.1)]
    cases += [FaultCase("speed-sensor:stuck"), FaultCase("speed-sensor:dropout")]
    cases += [FaultCase("current-sensor:gain", 0.5), FaultCase("current-sensor:dropout")]
    cases += [FaultCase("position-sensor:stuck")]
    return cases

