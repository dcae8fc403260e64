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
from collections import deque
from math import fsum, isfinite, sqrt

from ..decision import FaultKind, Judgement
from ..profile import DriveProfile
from ..sample import Sample

WINDOW = 100  # steps over which the angle and the integrated speed are compared
SIGMAS = 6.0  # healthy simulated drives stay below 5.2 over 10^6 windows

INVALID = Judgement(None, math.nan, "invalid")
FILLING = Judgement(None, math.nan, "filling")
STANDSTILL = Judgement(None, math.nan, "standstill")


class ConsistencyDetector:
    kind = FaultKind.MEASURING_SYSTEM

    def __init__(self, profile: DriveProfile):
        self.step = profile.step
        self._var_angle = (profile.accuracy.position / 3.0) ** 2
        self._var_speed = (profile.step * profile.accuracy.speed / 3.0) ** 2
        a_max = profile.motor.kM * profile.limits.current / profile.motor.J
        self._var_rule = (a_max * profile.step**2 / 2.0) ** 2
        self._max_turn = 2.0 * profile.limits.speed * WINDOW * profile.step
        self._resting = (WINDOW + 1) * profile.omega_min**2
        self.reset()

    def reset(self) -> None:
        self._angles: deque[float] = deque(maxlen=WINDOW + 1)
        self._increments: deque[float] = deque(maxlen=WINDOW)  # T * (w(k-1) + w(k)) / 2
        self._squares: deque[float] = deque(maxlen=WINDOW + 1)
        self._last_speed = math.nan
        self._integral = self._sum_squares = 0.0
        self._since_resum = 0

    def judge(self, sample: Sample) -> Judgement:
        w, phi = sample.speed, sample.position
        if not (isfinite(w) and isfinite(phi)):
            self.reset()
            return INVALID
        angles = self._angles
        if angles and abs(phi - angles[-1]) > self._max_turn:
            self.reset()
            angles = self._angles
        # the three windows fill together: full once there are WINDOW + 1 angles (and WINDOW increments)
        full = len(angles) == WINDOW + 1
        if angles:
            increment = 0.5 * self.step * (self._last_speed + w)
            if full:
                self._integral -= self._increments[0]
            self._increments.append(increment)
            self._integral += increment
        square = w * w
        if full:
            self._sum_squares -= self._squares[0]
        self._squares.append(square)
        self._sum_squares += square
        angles.append(phi)
        self._last_speed = w
        self._since_resum += 1
        if self._since_resum >= WINDOW:  # running sums drift: add them up afresh now and then
            self._integral, self._sum_squares = fsum(self._increments), fsum(self._squares)
            self._since_resum = 0
        if len(angles) <= WINDOW:
            return FILLING
        if self._sum_squares < self._resting:
            return STANDSTILL
        first = angles[0]
        sigma = sqrt(self._var_angle * (first * first + phi * phi)
                     + self._var_speed * self._sum_squares + self._var_rule)
        z = abs(phi - first - self._integral) / sigma
        return Judgement(z <= SIGMAS, z, "")
