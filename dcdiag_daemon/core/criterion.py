"""The decision criterion of eq. 19, step by step: the per-step path, compiled (setup.py).

Eq. 19:  min_k det(A~_k)^n * det(C_k) > gamma,  n = 3.

det C_k is taken at its low worst case prod(1 - h_i) (eq. 10): the factor
that makes the product smallest for a positive det A~_k, so a drive is never
judged identifiable on the strength of a lucky sensor.

Where eq. 22 divides by the measured speed the formula breaks; each step
therefore gets a verdict before it gets a value:

==========  ================================================  ==================
verdict     condition (w = omega^(k), w* = omega*(k+1),       eq. 19 value
            w*prev = omega*(k), the previous step's plan)
==========  ================================================  ==================
INVALID     w or w* is nan or infinite                         nan, not evaluated
STANDSTILL  |w| < omega_min and |w*| < omega_min               nan, not evaluated
STARTING    |w| < omega_min <= |w*|, but |w*prev| < omega_min  nan, not evaluated
STALLED     |w| < omega_min, |w*| and |w*prev| >= omega_min    -inf, judged
REVERSAL    both >= omega_min, opposite signs                  nan, not evaluated
EVALUATED   otherwise                                          det(A~)^3 * det C
==========  ================================================  ==================

STALLED is the limit of the formula (w*/w -> inf, det A~ -> -inf): a drive
commanded to move that does not, a jam or a lost speed reading, the case the
criterion exists to catch.  "Commanded to move" means for two steps running:
in the one step where a drive at rest is first told to leave it, its
measured speed cannot have left the band below omega_min yet (STARTING);
every start would otherwise be judged a stall.  Where the previous plan is
not known (the first step, or after a gap) it is taken equal to w*.
A REVERSAL step linearises across omega = 0, where eq. 20 is undefined; its
value would be large and positive and look healthy, so it is not evaluated.
A drive that decelerates towards rest (|w| >= omega_min, |w*| < omega_min)
is evaluated as usual.

The same verdicts and values over arrays of steps (replay, calibration), and
the rank criterion of eq. 7, are in ``core.criterion_arrays`` (plain Python,
numpy); tests check that they agree with ``Criterion.evaluate`` step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Final

from .measuring import det_c_lower
from .model import N_STATES, StateMatrix
from .profile import DriveProfile, MotorParameters
from .sample import finite

class Verdict(IntEnum):
    """What a step's inputs allow the criterion to say; see the module table."""

    EVALUATED = 0
    STALLED = 1
    STANDSTILL = 2
    STARTING = 3
    REVERSAL = 4
    INVALID = 5

    @property
    def judged(self) -> bool:
        """True where the step counts for the decision (EVALUATED, STALLED)."""
        return self <= Verdict.STALLED


# The members as module constants for the per-step path: reading an attribute of an Enum
# class costs as much as the rest of a comparison, and compiled (setup.py), a Final is a
# C variable where any other global is a dict look-up.
_EVALUATED: Final = Verdict.EVALUATED
_STALLED: Final = Verdict.STALLED
_STANDSTILL: Final = Verdict.STANDSTILL
_STARTING: Final = Verdict.STARTING
_REVERSAL: Final = Verdict.REVERSAL
_INVALID: Final = Verdict.INVALID
_NAN: Final = math.nan
_MINUS_INF: Final = -math.inf


@dataclass(frozen=True)
class Criterion:
    """Eq. 19 for one drive: the profile's model, step, det C and omega_min."""

    motor: MotorParameters
    step: float
    det_c: float
    omega_min: float
    gamma: float
    state_matrix: StateMatrix  # of ``motor`` and ``step``: det A~_k per step

    @classmethod
    def from_profile(cls, profile: DriveProfile) -> "Criterion":
        return cls(
            motor=profile.motor,
            step=profile.step,
            det_c=det_c_lower(profile.accuracy.as_tuple()),
            omega_min=profile.omega_min,
            gamma=profile.gamma,
            state_matrix=StateMatrix(profile.motor, profile.step),
        )

    def verdict(self, w_measured: float, w_planned: float, w_planned_before: float | None = None) -> Verdict:
        """The verdict of one step (module table)."""
        if not (finite(w_measured) and finite(w_planned)):
            return _INVALID
        omega_min = self.omega_min
        moving = abs(w_measured) >= omega_min
        commanded = abs(w_planned) >= omega_min
        if not moving:
            if not commanded:
                return _STANDSTILL
            if w_planned_before is not None and not abs(w_planned_before) >= omega_min:
                return _STARTING
            return _STALLED
        if commanded and (w_measured > 0.0) != (w_planned > 0.0):
            return _REVERSAL
        return _EVALUATED

    def evaluate(self, w_measured: float, w_planned: float,
                 w_planned_before: float | None = None) -> tuple[Verdict, float]:
        """(verdict, eq. 19 value det(A~_k)^n * det C) of one step."""
        verdict = self.verdict(w_measured, w_planned, w_planned_before)
        if verdict is _EVALUATED:
            det_a = self.state_matrix.det(w_measured, w_planned)
            # math.pow of two floats, not **: compiled, it is C's pow(det_a, 3.0), where ** boxed both operands
            # and called the interpreter's float power (which calls the same pow)
            return verdict, math.pow(det_a, float(N_STATES)) * self.det_c
        if verdict is _STALLED:
            return verdict, _MINUS_INF
        return verdict, _NAN
