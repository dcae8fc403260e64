"""The per-drive state estimator: a discrete Kalman filter on the paper's model.

State x = [I, omega, phi, M]: the paper's three (eq. 2-3, 20) and the load
torque M, which eq. 3 takes as a known input and a drive in the field does
not report, as a random-walk disturbance state.  Control u = U, the
armature voltage the step's frames carry.  The transition is eq. 4,
forward Euler with step T (x(k+1) = (E + T*A) x(k) + T*B u(k)), on the
linear form of eq. 2-3 with M a state instead of the M_H that eq. 22 folds
into the speed entry:

    I(k+1)   = (1 - T*R/L) I  - T*kE/L omega          + T/L U
    w(k+1)   = T*kM/J I + (1 - T*kfr/J) omega - T/J M
    phi(k+1) = phi + T omega
    M(k+1)   = M                                        (+ its random walk)

Measurement (eq. 8): y_i = x_i (1 + e_i), e_i ~ N(0, (h_i/3)^2); C = E in
the mean, and channel i's noise variance is (h_i/3 * x_i)^2, taken at the
predicted x_i so that a reading that drops to 0 does not also claim to be
exact.  A reading's rounding to its signal's step (``Resolution``, from the
DBC on a bus), and a floor of FLOOR_SHARE of the channel's full scale, keep a
reading of 0 from being certain.  The channels are independent, so the
update takes them one at a time (current, speed, angle): each step's three
normalised innovations nu_i / sqrt(S_i) are then independent N(0, 1) when
the drive is the model, the residuals the detectors test.

Process noise Q (per step, diagonal): what the nominal model cannot know
about a serviceable drive.  The tolerance bands of the drive's parameters
(the profile's ``Tolerances``, which calibration draws from: dR the
largest departure of R, warm-up included, dk of kE = kM, dJ, dkfr) turn
into an unmodelled voltage dR*R*|I| + dk*kE*|omega| on the current equation
and an unmodelled torque dk*kM*|I| + dkfr*kfr*|omega| + dJ*J*|d_omega|/T on
the speed equation; Euler's own error
(it holds I and omega over the step: half of R*dI + kE*d_omega, resp.
kM*dI + kfr*d_omega, with the step's predicted changes; T^2/2 * a_max on
the angle); and the load's random walk, which lets M move
by LOAD_STEP_SHARE of the stall torque kM*I_max in a step, so that the
filter follows a load step within a few steps.

The per-step path is scalar arithmetic on floats (compiled, setup.py): the
4x4 covariance is symmetric and kept as its ten upper entries.
"""

from __future__ import annotations

import math
from math import sqrt
from typing import Final

from .profile import DriveProfile
from .sample import Sample, finite

FLOOR_SHARE: Final = 1e-4
"""A channel's noise never falls below h_i/3 times this share of its full scale (I_max, w_max, w_max*T)."""
LOAD_STEP_SHARE: Final = 0.03
"""sigma of the load's random walk per step, as a share of the stall torque kM*I_max."""


def band_deviation(band: tuple[float, float], rise: float = 1.0) -> float:
    """The largest relative departure from nominal within ``band``, its top times a ``rise`` >= 1 (warm-up)."""
    low, high = band
    return max(1.0 - low, high * rise - 1.0)


class Resolution:
    """The step between two values each channel's signal carries (A, rad/s, rad, V); 0 where continuous.

    A reading rounded to a step q errs by up to q/2, uniformly: variance q^2/12,
    beside the relative noise of eq. 8 (which vanishes at a reading of 0).
    """

    def __init__(self, current: float = 0.0, speed: float = 0.0, position: float = 0.0, voltage: float = 0.0):
        self.current = current
        self.speed = speed
        self.position = position
        self.voltage = voltage


class StateEstimator:
    """One drive's filter; ``update(sample)`` once per step, then read the estimate and innovations.

    ``valid`` is False where the step could not be estimated (no voltage, a
    reading that is nan or infinite left the filter nothing to go on, the
    filter just started); the innovations are nan then.
    """

    def __init__(self, profile: DriveProfile, resolution: Resolution | None = None):
        m, t, h, lim = profile.motor, profile.step, profile.accuracy, profile.limits
        q = resolution if resolution is not None else Resolution()
        self.step = t
        self._a = 1.0 - t * m.R / m.L
        self._b = -t * m.kE / m.L
        self._g = t / m.L
        self._c = t * m.kM / m.J
        self._d = 1.0 - t * m.kfr / m.J
        self._e = -t / m.J
        bands = profile.tolerances
        band_r = band_deviation(bands.R, 1.0 + bands.copper_tempco * bands.warm_up)
        band_k, band_j, band_kfr = band_deviation(bands.k), band_deviation(bands.J), band_deviation(bands.kfr)
        self._q_volt_i = band_r * m.R  # unmodelled volts per ampere
        self._q_volt_w = band_k * m.kE  # per rad/s
        self._q_torque_i = band_k * m.kM  # unmodelled N*m per ampere
        self._q_torque_w = band_kfr * m.kfr  # per rad/s
        self._q_torque_dw = band_j * m.J / t  # per rad/s of the step's change of speed: J's share of it
        # Euler's own error: the integral of R*I + kE*omega (kM*I + kfr*omega) over a step in which I and
        # omega move by dI, d_omega is off by about half of R*dI + kE*d_omega
        self._euler_volt_i, self._euler_volt_w = 0.5 * m.R, 0.5 * m.kE
        self._euler_torque_i, self._euler_torque_w = 0.5 * m.kM, 0.5 * m.kfr
        stall = m.kM * lim.current
        a_max = stall / m.J
        self._q_angle = (0.5 * t * t * a_max) ** 2
        self._q_load = (LOAD_STEP_SHARE * stall) ** 2
        self._rel_i = (h.current / 3.0) ** 2
        self._rel_w = (h.speed / 3.0) ** 2
        self._rel_phi = (h.position / 3.0) ** 2
        self._floor_i = (h.current / 3.0 * FLOOR_SHARE * lim.current) ** 2 + q.current**2 / 12.0
        self._floor_w = (h.speed / 3.0 * FLOOR_SHARE * lim.speed) ** 2 + q.speed**2 / 12.0
        self._floor_phi = (h.position / 3.0 * FLOOR_SHARE * lim.speed * t) ** 2 + q.position**2 / 12.0
        self._voltage_var = q.voltage**2 / 12.0
        self._initial_load_var = stall * stall
        self._voltage = math.nan  # U(k) of the last step: the input that takes it to this one
        self.current = self.speed = self.position = self.load = math.nan
        self.nu_current = self.nu_speed = self.nu_position = math.nan
        self.valid = False
        self._running = False
        self._p00 = self._p01 = self._p02 = self._p03 = 0.0
        self._p11 = self._p12 = self._p13 = 0.0
        self._p22 = self._p23 = self._p33 = 0.0

    def reset(self) -> None:
        """Start afresh at the next step (a gap in the steps, a filter that lost its way)."""
        self._running = False
        self.valid = False
        self.nu_current = self.nu_speed = self.nu_position = math.nan

    @property
    def load_variance(self) -> float:
        """The variance of the load estimate M^ (the covariance's last diagonal entry)."""
        return self._p33

    def update(self, sample: Sample) -> bool:
        """Predict from the last step with its voltage, correct with this step's readings; True if valid."""
        i_y, w_y, phi_y = sample.current, sample.speed, sample.position
        if not self._running:
            return self._start(sample)
        u = self._voltage
        self._voltage = sample.voltage
        t = self.step
        a, b, c, d, e = self._a, self._b, self._c, self._d, self._e
        i0, w0, m0 = self.current, self.speed, self.load
        # predict x- = F x + G u
        i1 = a * i0 + b * w0 + self._g * u
        w1 = c * i0 + d * w0 + e * m0
        phi1 = self.position + t * w0
        # P- = F P F^T + Q, F = [[a, b, 0, 0], [c, d, 0, e], [0, t, 1, 0], [0, 0, 0, 1]]
        p00, p01, p02, p03 = self._p00, self._p01, self._p02, self._p03
        p11, p12, p13 = self._p11, self._p12, self._p13
        p22, p23, p33 = self._p22, self._p23, self._p33
        r00 = a * p00 + b * p01
        r01 = a * p01 + b * p11
        r02 = a * p02 + b * p12
        r03 = a * p03 + b * p13
        r10 = c * p00 + d * p01 + e * p03
        r11 = c * p01 + d * p11 + e * p13
        r12 = c * p02 + d * p12 + e * p23
        r13 = c * p03 + d * p13 + e * p33
        r21 = t * p11 + p12
        r22 = t * p12 + p22
        r23 = t * p13 + p23
        ai, aw = abs(i0), abs(w0)
        di, dw = abs(i1 - i0), abs(w1 - w0)  # Euler holds I and omega over the step; they move by about this
        volts = self._q_volt_i * ai + self._q_volt_w * aw + self._euler_volt_i * di + self._euler_volt_w * dw
        torque = (self._q_torque_i * ai + self._q_torque_w * aw + self._q_torque_dw * dw
                  + self._euler_torque_i * di + self._euler_torque_w * dw)
        g = self._g
        p00 = a * r00 + b * r01 + g * g * (volts * volts + self._voltage_var)
        p01 = c * r00 + d * r01 + e * r03
        p02 = t * r01 + r02
        p03 = r03
        p11 = c * r10 + d * r11 + e * r13 + e * e * torque * torque
        p12 = t * r11 + r12
        p13 = r13
        p22 = t * r21 + r22 + self._q_angle
        p23 = r23
        p33 = p33 + self._q_load
        # the readings' noise of eq. 8 at the predicted state, before any correction
        r_i = self._rel_i * i1 * i1 + self._floor_i
        r_w = self._rel_w * w1 * w1 + self._floor_w
        r_phi = self._rel_phi * phi1 * phi1 + self._floor_phi
        # The three scalar updates are written out, one per channel, not one function over an index:
        # compiled, the ten entries stay C doubles in locals; a shared function would box them per call.
        # correct with the current reading: H = [1, 0, 0, 0]
        if finite(i_y):
            s = p00 + r_i
            nu = i_y - i1
            self.nu_current = nu / sqrt(s)
            k0, k1, k2, k3 = p00 / s, p01 / s, p02 / s, p03 / s
            i1 += k0 * nu
            w1 += k1 * nu
            phi1 += k2 * nu
            m0 += k3 * nu
            p11 -= k1 * p01
            p12 -= k1 * p02
            p13 -= k1 * p03
            p22 -= k2 * p02
            p23 -= k2 * p03
            p33 -= k3 * p03
            p00, p01, p02, p03 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02, p03 - k0 * p03
        else:
            self.nu_current = math.nan
        # the speed reading: H = [0, 1, 0, 0]
        if finite(w_y):
            s = p11 + r_w
            nu = w_y - w1
            self.nu_speed = nu / sqrt(s)
            k0, k1, k2, k3 = p01 / s, p11 / s, p12 / s, p13 / s
            i1 += k0 * nu
            w1 += k1 * nu
            phi1 += k2 * nu
            m0 += k3 * nu
            p00 -= k0 * p01
            p02 -= k0 * p12
            p03 -= k0 * p13
            p22 -= k2 * p12
            p23 -= k2 * p13
            p33 -= k3 * p13
            p01, p11, p12, p13 = p01 - k0 * p11, p11 - k1 * p11, p12 - k1 * p12, p13 - k1 * p13
        else:
            self.nu_speed = math.nan
        # the angle reading: H = [0, 0, 1, 0]
        if finite(phi_y):
            s = p22 + r_phi
            nu = phi_y - phi1
            self.nu_position = nu / sqrt(s)
            k0, k1, k2, k3 = p02 / s, p12 / s, p22 / s, p23 / s
            i1 += k0 * nu
            w1 += k1 * nu
            phi1 += k2 * nu
            m0 += k3 * nu
            p00 -= k0 * p02
            p01 -= k0 * p12
            p03 -= k0 * p23
            p11 -= k1 * p12
            p13 -= k1 * p23
            p33 -= k3 * p23
            p02, p12, p22, p23 = p02 - k0 * p22, p12 - k1 * p22, p22 - k2 * p22, p23 - k2 * p23
        else:
            self.nu_position = math.nan
        if not (finite(i1) and finite(w1) and finite(phi1) and finite(m0) and finite(p33)
                and finite(u)):
            self.reset()
            return False
        self.current, self.speed, self.position, self.load = i1, w1, phi1, m0
        self._p00, self._p01, self._p02, self._p03 = p00, p01, p02, p03
        self._p11, self._p12, self._p13 = p11, p12, p13
        self._p22, self._p23, self._p33 = p22, p23, p33
        self.valid = True
        return True

    def _start(self, sample: Sample) -> bool:
        """The first step: the readings as they are, with their noise; the load unknown within the stall torque.

        Not valid: there are no innovations before a prediction.
        """
        i_y, w_y, phi_y, u = sample.current, sample.speed, sample.position, sample.voltage
        self.valid = False
        self.nu_current = self.nu_speed = self.nu_position = math.nan
        if not (finite(i_y) and finite(w_y) and finite(phi_y) and finite(u)):
            return False
        self.current, self.speed, self.position, self.load = i_y, w_y, phi_y, 0.0
        self._voltage = u
        self._p00 = self._rel_i * i_y * i_y + self._floor_i
        self._p11 = self._rel_w * w_y * w_y + self._floor_w
        self._p22 = self._rel_phi * phi_y * phi_y + self._floor_phi
        self._p33 = self._initial_load_var
        self._p01 = self._p02 = self._p03 = self._p12 = self._p13 = self._p23 = 0.0
        self._running = True
        return False
