"""The measuring system against itself: the angle must be the integral of the speed.

The channels' accuracies h_i enter eq. 19 through det C and the condition of
eq. 17; they are a claim about the measuring system, and this detector
checks the claim.  Over the last ``WINDOW`` steps the angle reading must
advance as the speed readings integrate (trapezoid rule):

    z = |phi(k) - phi(k-N) - T * sum'(omega)| / sigma

where sigma holds what eq. 8 allows: the two angle readings' errors
(h_phi/3 relative each), the speed readings' errors (h_omega/3 relative
each), and the trapezoid rule's own error at a change of acceleration,
a_max * T^2 / 2 with a_max = kM * I_max / J.  A step fails when z exceeds
``SIGMAS``: a speed or angle channel whose gain, offset or reading is off
(stuck, dropped out, mis-scaled) beyond its stated accuracy.  A jump of the
angle faster than the drive can turn (a position that wraps at its integer
range, a re-homed encoder) restarts the window instead.  A window in which
the drive has hardly moved (rms speed below omega_min) is not judged: a
scaled or frozen reading of nothing proves nothing, and a fault raised in
motion must not clear just because the drive came to rest.
"""

from __future__ import annotations

import math
from math import fsum, sqrt
from typing import Final

from ..decision import FaultKind, Judgement
from ..profile import DriveProfile
from ..sample import Sample, finite
from . import Detector

WINDOW: Final = 100  # steps over which the angle and the integrated speed are compared
SLOTS: Final = WINDOW + 1  # readings a window of WINDOW steps spans
SIGMAS: Final = 6.0  # healthy simulated drives stay below 5.2 over 10^6 windows

INVALID: Final = Judgement(None, math.nan, "invalid")
FILLING: Final = Judgement(None, math.nan, "filling")
STANDSTILL: Final = Judgement(None, math.nan, "standstill")


class ConsistencyDetector(Detector):
    """The window's readings live in rings of SLOTS slots, overwritten in place.

    Slot ``_head`` holds step k - WINDOW once the window is full: its angle is
    phi(k-N), and its increment and square are the ones leaving the sums.
    """

    kind = FaultKind.MEASURING_SYSTEM

    def __init__(self, profile: DriveProfile):
        self.step = profile.step
        self._var_angle = (profile.accuracy.position / 3.0) ** 2
        self._var_speed = (profile.step * profile.accuracy.speed / 3.0) ** 2
        a_max = profile.motor.kM * profile.limits.current / profile.motor.J
        self._var_rule = (a_max * profile.step**2 / 2.0) ** 2
        self._max_turn = 2.0 * profile.limits.speed * WINDOW * profile.step
        self._resting = SLOTS * profile.omega_min**2
        self._angles: list[float] = [0.0] * SLOTS
        self._increments: list[float] = [0.0] * SLOTS  # T * (w(k-1) + w(k)) / 2; a step's first is 0
        self._squares: list[float] = [0.0] * SLOTS
        self.reset()

    def reset(self) -> None:
        self._head = 0  # the oldest slot
        self._count = 0  # steps in the rings, up to SLOTS
        self._last_speed = math.nan
        self._integral = self._sum_squares = 0.0
        self._since_resum = 0

    def threshold(self) -> float:
        """SIGMAS: a step fails when z is beyond it."""
        return SIGMAS

    def judge(self, sample: Sample) -> Judgement:
        w, phi = sample.speed, sample.position
        if not (finite(w) and finite(phi)):
            self.reset()
            return INVALID
        angles, increments, squares = self._angles, self._increments, self._squares
        if self._count and abs(phi - angles[(self._head + self._count - 1) % SLOTS]) > self._max_turn:
            self.reset()
        increment = 0.5 * self.step * (self._last_speed + w) if self._count else 0.0
        square = w * w
        if self._count == SLOTS:
            # the oldest step leaves: its increment (from the step before it) and its square;
            # the new oldest's increment leaves the integral too, it looks back outside the window
            slot = self._head
            self._head = (slot + 1) % SLOTS
            self._integral -= increments[self._head]
            self._sum_squares -= squares[slot]
        else:
            slot = (self._head + self._count) % SLOTS
            self._count += 1
        angles[slot], increments[slot], squares[slot] = phi, increment, square
        self._integral += increment
        self._sum_squares += square
        self._last_speed = w
        self._since_resum += 1
        if self._since_resum >= WINDOW:  # running sums drift: add them up afresh now and then
            self._resum()
        if self._count < SLOTS:
            return FILLING
        if self._sum_squares < self._resting:
            return STANDSTILL
        first = angles[self._head]
        sigma = sqrt(self._var_angle * (first * first + phi * phi)
                     + self._var_speed * self._sum_squares + self._var_rule)
        z = abs(phi - first - self._integral) / sigma
        return Judgement(z <= SIGMAS, z, "")

    def _resum(self) -> None:
        """The sums over the window afresh: squares of every step in it, increments of all but the oldest."""
        slots = [(self._head + i) % SLOTS for i in range(self._count)]
        self._integral = fsum([self._increments[s] for s in slots[1:]])
        self._sum_squares = fsum([self._squares[s] for s in slots])
        self._since_resum = 0
