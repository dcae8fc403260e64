"""The identifiability criteria: rank (eq. 7) and the decision criterion (eq. 19).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from math import isfinite
from typing import Final

import numpy as np

from .measuring import det_c_lower
from .model import N_STATES, det_state_matrix, det_state_matrix_array
from .profile import DriveProfile, MotorParameters

RANK_RTOL = 1e-9
"""Eq. 7 counts a singular value as non-zero when it exceeds RANK_RTOL times the largest."""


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


def observability_matrix(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """[C^T, A^T C^T, (A^T)^2 C^T, ..., (A^T)^(n-1) C^T] of eq. 7."""
    a = np.asarray(a, dtype=float)
    c = np.asarray(c, dtype=float)
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"state matrix A must be square; got shape {a.shape}")
    if c.ndim != 2 or c.shape[1] != n:
        raise ValueError(f"measurement matrix C must have {n} columns; got shape {c.shape}")
    blocks = [c.T]
    for _ in range(n - 1):
        blocks.append(a.T @ blocks[-1])
    return np.hstack(blocks)


def observability_rank(a: np.ndarray, c: np.ndarray, rtol: float = RANK_RTOL) -> int:
    """The rank of eq. 7, counting singular values above rtol * the largest."""
    s = np.linalg.svd(observability_matrix(a, c), compute_uv=False)
    if s.size == 0 or s[0] == 0.0:
        return 0
    return int(np.count_nonzero(s > rtol * s[0]))


def rank_criterion(a: np.ndarray, c: np.ndarray, rtol: float = RANK_RTOL) -> bool:
    """Eq. 7: the drive is observable / identifiable at this step when the rank is n."""
    return observability_rank(a, c, rtol) == np.asarray(a).shape[0]


@dataclass(frozen=True)
class Criterion:
    """Eq. 19 for one drive: the profile's model, step, det C and omega_min."""

    motor: MotorParameters
    step: float
    det_c: float
    omega_min: float
    gamma: float

    @classmethod
    def from_profile(cls, profile: DriveProfile) -> "Criterion":
        return cls(
            motor=profile.motor,
            step=profile.step,
            det_c=det_c_lower(profile.accuracy.as_tuple()),
            omega_min=profile.omega_min,
            gamma=profile.gamma,
        )

    def verdict(self, w_measured: float, w_planned: float, w_planned_before: float | None = None) -> Verdict:
        """The verdict of one step (module table)."""
        if not (isfinite(w_measured) and isfinite(w_planned)):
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
            det_a = det_state_matrix(self.motor, self.step, w_measured, w_planned)
            return verdict, det_a**N_STATES * self.det_c
        if verdict is _STALLED:
            return verdict, _MINUS_INF
        return verdict, _NAN

    def verdicts(self, w_measured, w_planned, w_planned_before=None) -> np.ndarray:
        """The verdicts of many steps, as an int8 array of ``Verdict`` values.

        ``w_planned_before`` defaults to ``w_planned``, as for ``verdict``
        (use ``previous_plan`` for consecutive steps).
        """
        w = np.asarray(w_measured, dtype=float)
        w_star = np.asarray(w_planned, dtype=float)
        before = w_star if w_planned_before is None else np.asarray(w_planned_before, dtype=float)
        moving = np.abs(w) >= self.omega_min
        commanded = np.abs(w_star) >= self.omega_min
        reversal = moving & commanded & ((w > 0.0) != (w_star > 0.0))
        out = np.full(np.broadcast(w, w_star, before).shape, Verdict.EVALUATED, dtype=np.int8)
        out[reversal] = Verdict.REVERSAL
        out[~moving & commanded] = Verdict.STALLED
        out[~moving & commanded & ~(np.abs(before) >= self.omega_min)] = Verdict.STARTING
        out[~moving & ~commanded] = Verdict.STANDSTILL
        out[~(np.isfinite(w) & np.isfinite(w_star))] = Verdict.INVALID
        return out

    def evaluate_array(self, w_measured, w_planned, w_planned_before=None) -> tuple[np.ndarray, np.ndarray]:
        """(verdicts, eq. 19 values) of many steps; agrees with ``evaluate`` step by step."""
        verdicts = self.verdicts(w_measured, w_planned, w_planned_before)
        det_a = det_state_matrix_array(self.motor, self.step, w_measured, w_planned)
        with np.errstate(over="ignore", invalid="ignore"):  # only where not EVALUATED
            values = np.where(verdicts == Verdict.EVALUATED, det_a**N_STATES * self.det_c, np.nan)
        values[verdicts == Verdict.STALLED] = -np.inf
        return verdicts, values

    def identifiable(self, minimum: float) -> bool:
        """The decision of eq. 19 for a window's minimum: min > gamma."""
        return minimum > self.gamma


def previous_plan(w_planned: np.ndarray) -> np.ndarray:
    """omega*(k) for each step k of consecutive steps along the last axis; the first takes its own."""
    w_planned = np.asarray(w_planned, dtype=float)
    return np.concatenate([w_planned[..., :1], w_planned[..., :-1]], axis=-1)


def window_minimum(values: np.ndarray, window: int) -> np.ndarray:
    """The minimum of eq. 19 over each run of ``window`` consecutive judged values.

    Element j is min(values[j : j + window]); the input holds judged steps only.
    """
    values = np.asarray(values, dtype=float)
    if window < 1:
        raise ValueError(f"window must be at least 1 step; got {window}")
    if values.size < window:
        return np.empty(0)
    return np.lib.stride_tricks.sliding_window_view(values, window).min(axis=-1)
