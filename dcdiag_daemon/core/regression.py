"""The drive model as linear regressions, and recursive least squares on them.

Both equations of the paper's model (eq. 2-3) are linear in parameters:

    electrical  U = R*I + L*dI/dt + kE*omega                 theta_e = [R, L, kE]
    mechanical  d omega/dt = (kM/J)*I - (kfr/J)*omega - M/J   theta_m = [kM/J, kfr/J, M/J]

This module holds the one definition of their regressor rows, used by the
online estimator (per step, compiled: setup.py) and by ``identify`` (a whole
log, in batch: ``core.least_squares``).

Integral form over a window, not derivatives
--------------------------------------------
A derivative from 1 ms samples is mostly noise: at 150 rad/s a speed reading
with h = 1 % has sigma = h*|omega|/3 = 0.5 rad/s, so a one-step difference
carries sqrt(2)*0.5/1 ms = 700 rad/s^2 of noise, against ramps of about
1000 rad/s^2.  Worse for a fit, two consecutive differences share a reading,
so their errors correlate (-1/2) and the covariance least squares reports
for them is wrong.  Integrated over a window [t_a, t_b] of n steps the
derivatives become end-point differences:

    integral U dt = R * integral I dt + L * (I_b - I_a) + kE * integral omega dt
    omega_b - omega_a = (kM/J) * integral I dt - (kfr/J) * integral omega dt - (M/J) * (t_b - t_a)

Divided by the span t_b - t_a, each row keeps the units and the meaning of
theta of the differential form.  The speed difference over n steps carries
n times less noise per unit of acceleration; the integrals are trapezoid
sums of n + 1 readings, whose noise averages out; U(k) is the mean voltage
over [t_k, t_k+1) (``sample.Sample``), so its integral is exact.  A window
begins at the sample after the previous window's last, so no two windows
share a reading: their errors are independent, as least squares assumes.
The trapezoid rule errs only where a signal bends within one step (a current
loop faster than T); ``DEFAULT_WINDOW`` keeps windows short beside a ramp
(about 100 ms) and long beside a step.

The mechanical row may also weigh each step's equation by v_j, a
modulating function zero at the window's ends (``step_weights``); summed by
parts, sum_j v_j (omega_j+1 - omega_j) = -sum_k (v_k - v_k-1) omega_k, so that
every speed reading carries the acceleration, not only the two ends, and the
model stays exact (the integrals weigh the readings by v as well).  Over
n steps white speed noise then gives the value about 6/n of the end-point
difference's variance.  The online mechanical estimate uses it (``Window``'s
``modulated``); ``identify`` keeps the plain rows, whose step intervals its
held-command stretches count.

The noise a row carries follows from the channels' accuracies (eq. 8:
sigma_i = h_i*|x_i|/3, ``ChannelNoise``): ``Window`` sums the readings'
variances with the weights the trapezoid gives them, and its
``electrical_variance`` and ``mechanical_variance`` turn them into the
variance of a row's residual at given parameters.  Weighting each row by its inverse gives a weighted fit
whose normalised residual has unit variance when the model holds.

Recursive least squares with forgetting and an excitation test
--------------------------------------------------------------
``RecursiveLeastSquares`` updates theta and its covariance P per row, with
a forgetting factor.  Where the rows stop being informative (a cruise at one
speed: I, omega and 1 are proportional, so R and kE, or kM/J, kfr/J and M/J,
cannot be told apart) an RLS with forgetting winds up its covariance and
drifts on noise.  So it keeps beside P a forgotten information matrix of the
recent rows, F = sum lambda^j * w * phi phi^T, and updates only while F,
scaled to unit diagonal, has its least eigenvalue above ``min_excitation``:
the rank idea of eq. 7 applied to the parameters, made scale-free so that
amperes and radians per second weigh alike.  Otherwise it holds its
estimate and says ``excited`` is False.

A held row is not lost: its information (w phi phi^T, w phi y), forgotten
as F forgets it, is kept aside and joins theta and P at the next excited row
(the batch solution of the fit's own P and theta with those rows, P never
forgotten while held: no wind-up).  A start from rest holds the rows at rest,
which tell U0 from the rest, and the first ramp, which tells kE from U0, until
their information passes the test: dropped, they left the fit to settle on
the cruise after, which at one speed cannot tell kE from U0 (the 100 W
servo's first ramp is 3 rows of 10 ms: its kE went to 0 within 0.4 s of its
first cruise and U0 to 21 V, with a covariance that claimed 1 %, and the level
taken from it raised flux or a speed gain at its first stop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from .sample import finite

ELECTRICAL: Final = ("R", "L", "kE")
"""The names of theta_e, in the order of an electrical row."""
MECHANICAL: Final = ("kM/J", "kfr/J", "M/J")
"""The names of theta_m, in the order of a mechanical row."""

DEFAULT_WINDOW: Final = 10
"""Steps per window: 10 ms at T = 1 ms, a tenth of a typical ramp; see the module docstring."""

DEFAULT_MIN_EXCITATION: Final = 1e-3
"""Least eigenvalue of the unit-diagonal information matrix below which the rows count as not exciting."""


def electrical_row(current_start: float, current_end: float, current_integral: float, speed_integral: float,
                   span: float) -> list[float]:
    """The regressors of the electrical equation over a window of ``span`` s, for theta_e = [R, L, kE].

    Its value (left-hand side) is ``voltage_integral / span``, the mean voltage.
    """
    return [current_integral / span, (current_end - current_start) / span, speed_integral / span]


def step_weights(length: int, modulated: bool) -> list[float]:
    """The weight v_j of each step's equation in a mechanical row of ``length`` steps; they sum to ``length``.

    Plain (all 1): the row is the equation integrated over the window, its
    value the end-point difference (omega_b - omega_a) / span, which only two
    readings carry.  Modulated, v_j proportional to u (1 - u) at the step's
    middle u = (j + 1/2) / length (a modulating function, zero at both ends):
    summed by parts, the value becomes a weighted sum of every reading of
    omega, the model still exact, and its variance from white speed noise
    about 6 / length of the end-point difference's (12 sigma^2 / (n span^2)
    against 2 sigma^2 / span^2): over 50 steps, 8 times the information per row.
    """
    if not modulated:
        return [1.0] * length
    shape = [(j + 0.5) / length * (1.0 - (j + 0.5) / length) for j in range(length)]
    total = sum(shape)
    return [length * v / total for v in shape]


class ChannelNoise:
    """The noise of one channel's reading x (eq. 8): variance (h*|x|/3)^2 + floor^2.

    ``floor`` is the standard deviation that remains at x = 0: the
    resolution q of the signal on the bus (q/sqrt(12), quantisation), which
    a purely relative model would take for a perfect reading at rest.
    """

    def __init__(self, accuracy: float, floor: float = 0.0):
        if not (accuracy >= 0.0 and floor >= 0.0):
            raise ValueError(f"a channel's accuracy and noise floor must be >= 0; got {accuracy}, {floor}")
        self.relative = accuracy / 3.0
        self.floor = floor

    def variance(self, reading: float) -> float:
        sd = self.relative * reading
        return sd * sd + self.floor * self.floor


class Window:
    """Trapezoid integrals of I, omega and U over ``length`` steps of ``step`` s, and the rows they make.

    ``push`` each step's readings in order; it returns True when they close
    a window, and until the next push the window's ``electrical_regressors``,
    ``electrical_value`` (nan without a voltage reading), ``mechanical_regressors``
    and ``mechanical_value`` hold its rows, and ``electrical_variance`` and
    ``mechanical_variance`` the variance their residuals get from the
    channels' noise.  A nan reading or a step that is not ``continuous``
    with the one before starts a new window there.
    """

    def __init__(self, length: int = DEFAULT_WINDOW, step: float = 1e-3,
                 current_noise: ChannelNoise | None = None, speed_noise: ChannelNoise | None = None,
                 modulated: bool = False):
        if length < 1:
            raise ValueError(f"a window needs at least 1 step; got {length}")
        if not step > 0.0:
            raise ValueError(f"the step must be positive; got {step}")
        self.length = length
        self.step = step
        self.span = length * step
        # The mechanical row weighs each step's equation by v_j (``step_weights``); reading k then enters
        # the value with alpha_k and the integrals with beta_k (summation by parts, v_-1 = v_n = 0).
        v = step_weights(length, modulated)
        self._alpha = [((v[k - 1] if k > 0 else 0.0) - (v[k] if k < length else 0.0)) / self.span
                       for k in range(length + 1)]
        self._beta = [0.5 * step * ((v[k - 1] if k > 0 else 0.0) + (v[k] if k < length else 0.0)) / self.span
                      for k in range(length + 1)]
        self._jump_weight = [0.5 * step * vj / self.span for vj in v]  # a step's trapezoid error in the row
        self.current_noise = current_noise if current_noise is not None else ChannelNoise(0.0)
        self.speed_noise = speed_noise if speed_noise is not None else ChannelNoise(0.0)
        # a new list per closed window, never changed after: a caller may keep the rows it is given
        self.electrical_regressors: list[float] = [math.nan, math.nan, math.nan]
        self.electrical_value = math.nan
        self.mechanical_regressors: list[float] = [math.nan, math.nan, math.nan]
        self.mechanical_value = math.nan
        self._steps = -1  # steps into the open window; -1: none open
        self._current_start = self._current_last = self._speed_last = math.nan
        self._current_integral = self._speed_integral = self._voltage_integral = 0.0
        self._voltage = math.nan
        # noise: variance of the integrals (sum of (trapezoid weight)^2 * variance) and of the end readings
        self._current_integral_var = self._speed_integral_var = 0.0
        self._current_start_var = self._current_end_var = self._speed_start_var = 0.0
        # the mechanical row's sums: value, mean I and mean omega (weighted), and its noise's quadratic form in b
        self._m_value = self._m_current = self._m_speed = 0.0
        self._m_value_var = self._m_cross_var = self._m_speed_var = self._m_current_var = 0.0

    def reset(self) -> None:
        """Drop the open window."""
        self._steps = -1

    def push(self, current: float, speed: float, voltage: float, continuous: bool = True) -> bool:
        """One step's readings (A, rad/s, V; voltage nan when not measured); True when a window closes here."""
        if not (finite(current) and finite(speed)):
            self._steps = -1
            return False
        if self._steps < 0 or not continuous:
            self._open(current, speed, voltage)
            return False
        t, half = self.step, 0.5 * self.step
        # The trapezoid's own error: a current monotone within the step integrates to between T*I_k and
        # T*I_k+1, at most T*|dI|/2 from the trapezoid; counted as uniform within that bound.  Where the
        # current loop moves I within a step this is what down-weights the row, not the sensor.
        jump = half * (current - self._current_last)
        self._current_integral_var += jump * jump / 3.0
        self._current_integral += half * (self._current_last + current)
        self._speed_integral += half * (self._speed_last + speed)
        self._voltage_integral += t * self._voltage
        self._current_last, self._speed_last, self._voltage = current, speed, voltage
        self._steps += 1
        var_i, var_w = self.current_noise.variance(current), self.speed_noise.variance(speed)
        self._mechanical_reading(self._steps, current, speed, var_i, var_w, jump / half)
        if self._steps < self.length:  # an inner reading: trapezoid weight T
            self._current_integral_var += t * t * var_i
            self._speed_integral_var += t * t * var_w
            return False
        self._current_integral_var += half * half * var_i
        self._speed_integral_var += half * half * var_w
        self._current_end_var = var_i
        span = self.span
        self.electrical_regressors = electrical_row(self._current_start, current, self._current_integral,
                                                    self._speed_integral, span)
        self.electrical_value = self._voltage_integral / span  # nan if any voltage was missing
        self.mechanical_regressors = [self._m_current, -self._m_speed, -1.0]
        self.mechanical_value = self._m_value
        self._steps = -1  # the next window begins at the next reading: no reading shared
        return True

    def _open(self, current: float, speed: float, voltage: float) -> None:
        self._steps = 0
        self._current_start = self._current_last = current
        self._speed_last = speed
        self._voltage = voltage
        half = 0.5 * self.step
        self._current_start_var = self.current_noise.variance(current)
        self._speed_start_var = self.speed_noise.variance(speed)
        self._current_integral_var = half * half * self._current_start_var
        self._speed_integral_var = half * half * self._speed_start_var
        self._current_integral = self._speed_integral = self._voltage_integral = 0.0
        self._m_value = self._m_current = self._m_speed = 0.0
        self._m_value_var = self._m_cross_var = self._m_speed_var = self._m_current_var = 0.0
        self._mechanical_reading(0, current, speed, self._current_start_var, self._speed_start_var, 0.0)

    def _mechanical_reading(self, k: int, current: float, speed: float, var_i: float, var_w: float,
                            jump: float) -> None:
        """Reading k of the open window into the mechanical row's sums; ``jump`` the current's change over the
        step before it (the trapezoid's own error, as for the integrals: uniform within |v T dI / 2|)."""
        alpha, beta = self._alpha[k], self._beta[k]
        self._m_value += alpha * speed
        self._m_current += beta * current
        self._m_speed += beta * speed
        self._m_value_var += alpha * alpha * var_w
        self._m_cross_var += alpha * beta * var_w
        self._m_speed_var += beta * beta * var_w
        self._m_current_var += beta * beta * var_i
        if k > 0:
            error = self._jump_weight[k - 1] * jump
            self._m_current_var += error * error / 3.0

    def electrical_variance(self, theta: Sequence[float]) -> float:
        """Variance of the last electrical row's residual that the channels' noise causes, at theta_e = ``theta``.

        U is taken as exact (a drive reports its own PWM command); the current
        readings enter through R * mean I and L * (I_b - I_a) / span, the
        speed readings through kE * mean omega.  The end readings appear in
        both the mean and the difference (weight T/2 and +-1), hence the cross term.
        """
        span2 = self.span * self.span
        r, l, ke = theta[0], theta[1], theta[2]
        var_mean_i = self._current_integral_var / span2
        var_diff_i = (self._current_start_var + self._current_end_var) / span2
        cov = 0.5 * self.step * (self._current_end_var - self._current_start_var) / span2
        var_mean_w = self._speed_integral_var / span2
        return r * r * var_mean_i + l * l * var_diff_i + 2.0 * r * l * cov + ke * ke * var_mean_w

    def mechanical_variance(self, theta: Sequence[float]) -> float:
        """Variance of the last mechanical row's residual that the channels' noise causes, at theta_m = ``theta``.

        residual = value - a*(mean I) + b*(mean omega) + M/J: each speed
        reading enters the value (alpha_k) and the mean omega (beta_k), hence
        the cross term; the current readings enter (kM/J) * mean I.
        """
        a, b = theta[0], theta[1]
        return self._m_value_var + 2.0 * b * self._m_cross_var + b * b * self._m_speed_var + a * a * self._m_current_var


class RecursiveLeastSquares:
    """theta of y = phi . theta + e, updated one row at a time, with forgetting and an excitation test.

    ``initial`` is theta before any row, ``initial_variance`` the diagonal of
    its covariance P.  Rows weighted by the inverse variance of their error
    (``Window.electrical_variance``, ``Window.mechanical_variance``) make P the covariance
    of theta itself; with weight 1, P times ``residual_variance`` is.
    ``forgetting`` (lambda, 0 < lambda <= 1) discounts a row by lambda per
    later row: a memory of about 1/(1 - lambda) rows.  See the module
    docstring for ``min_excitation`` and holding.
    """

    def __init__(self, initial: Sequence[float], initial_variance: Sequence[float], forgetting: float = 1.0,
                 min_excitation: float = DEFAULT_MIN_EXCITATION):
        n = len(initial)
        if n < 1 or len(initial_variance) != n:
            raise ValueError(f"need one initial variance per parameter; got {n} parameters and "
                             f"{len(initial_variance)} variances")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"the forgetting factor must be in (0, 1]; got {forgetting}")
        if not 0.0 <= min_excitation < 1.0:
            raise ValueError(f"min_excitation must be in [0, 1); got {min_excitation}")
        if not all(v > 0.0 for v in initial_variance):
            raise ValueError(f"initial variances must be positive; got {list(initial_variance)}")
        self.n = n
        self.forgetting = forgetting
        self.min_excitation = min_excitation
        self.theta: list[float] = [float(v) for v in initial]
        self.covariance: list[list[float]] = [[float(initial_variance[i]) if i == j else 0.0 for j in range(n)]
                                              for i in range(n)]
        self.information: list[list[float]] = [[0.0] * n for _ in range(n)]
        # the rows held since the last update, forgotten as ``information`` is: sum w phi phi^T and sum w phi y
        self.held_information: list[list[float]] = [[0.0] * n for _ in range(n)]
        self.held_vector: list[float] = [0.0] * n
        self._held = False  # whether rows are held aside
        self.excited = False
        self.updates = 0
        self._cost = 0.0  # forgotten sum of w * e_prior * e_posterior: the weighted squared residuals
        self._count = 0.0  # forgotten number of rows that updated theta
        # scratch of each update, made once: P phi, and the excitation test's scaling and Cholesky factor
        self._p_phi = [0.0] * n
        self._scale = [0.0] * n
        self._lower = [0.0] * (n * n)

    def update(self, phi: list[float], y: float, weight: float = 1.0, counted: bool = True) -> bool:
        """One row; returns ``excited``: True if theta and P were updated, False if held.

        A row with a non-finite entry or a weight that is not positive is ignored (returns False).
        A row not ``counted`` (an outlier whose value the caller clipped) updates theta and P but not
        ``residual_variance``: its clipped error would say the rows scatter more than they do.
        """
        # Once per window (setup.py compiles it): plain loops over lists kept from the start, no
        # generator, comprehension or list made per row; the sums keep the order of sum(): results
        # are those of the plain-Python reference to the last bit.
        n, lam = self.n, self.forgetting
        if len(phi) != n or not (weight > 0.0 and finite(weight) and finite(y)):
            return False
        for i in range(n):
            if not finite(phi[i]):
                return False
        _forget_and_add(self.information, phi, weight, lam)
        self.excited = _least_scaled_eigenvalue_above(self.information, self.min_excitation, self._scale, self._lower)
        if not self.excited:
            _forget_and_add(self.held_information, phi, weight, lam)
            held_vector = self.held_vector
            for i in range(n):
                held_vector[i] = lam * held_vector[i] + weight * phi[i] * y
            self._held = True
            return False
        if self._held:
            self._merge_held()
        p, theta, p_phi = self.covariance, self.theta, self._p_phi
        spread = 0.0  # phi' P phi
        for i in range(n):
            row = p[i]
            v = 0.0
            for j in range(n):
                v += row[j] * phi[j]
            p_phi[i] = v
            spread += phi[i] * v
        prediction = 0.0
        for i in range(n):
            prediction += phi[i] * theta[i]
        error = y - prediction
        denominator = lam / weight + spread
        for i in range(n):
            gain = p_phi[i] / denominator
            theta[i] = theta[i] + gain * error
            row = p[i]
            for j in range(i, n):  # the upper triangle, mirrored: P stays symmetric to rounding
                v = (row[j] - gain * p_phi[j]) / lam
                row[j] = v
                p[j][i] = v
        prediction = 0.0
        for i in range(n):
            prediction += phi[i] * theta[i]
        if counted:
            posterior = y - prediction
            self._cost = lam * self._cost + weight * error * posterior
            self._count = lam * self._count + 1.0
        self.updates += 1
        return True

    def _merge_held(self) -> None:
        """The held rows joined to theta and P: P = (P^-1 + H)^-1, theta = P (P^-1 theta + h); then cleared."""
        n, held, held_vector = self.n, self.held_information, self.held_vector
        self._held = False
        information = _spd_inverse(self.covariance)
        if information is not None:
            vector = [0.0] * n
            for i in range(n):
                total = held_vector[i]
                for j in range(n):
                    total += information[i][j] * self.theta[j]
                    information[i][j] += held[i][j]
                vector[i] = total
            covariance = _spd_inverse(information)
            if covariance is not None:
                for i in range(n):
                    for j in range(i, n):  # symmetric to rounding
                        v = 0.5 * (covariance[i][j] + covariance[j][i])
                        covariance[i][j] = covariance[j][i] = v
                for i in range(n):
                    total = 0.0
                    for j in range(n):
                        total += covariance[i][j] * vector[j]
                    self.theta[i] = total
                self.covariance = covariance
        for i in range(n):
            held_vector[i] = 0.0
            row = held[i]
            for j in range(n):
                row[j] = 0.0

    @property
    def residual_variance(self) -> float:
        """The forgotten mean of the weighted squared residuals, per degree of freedom (nan before n + 1 rows)."""
        dof = self._count - self.n
        return self._cost / dof if dof > 0.0 else math.nan

    def standard_errors(self) -> list[float]:
        """sqrt of P's diagonal: theta's standard errors when rows are weighted by their inverse variance."""
        return [math.sqrt(max(self.covariance[i][i], 0.0)) for i in range(self.n)]


def _forget_and_add(matrix: list[list[float]], phi: list[float], weight: float, lam: float) -> None:
    """``matrix`` = lam * ``matrix`` + weight * phi phi^T, in place: a row's information, the older forgotten."""
    n = len(phi)
    for i in range(n):
        row = matrix[i]
        weighted = weight * phi[i]
        for j in range(n):
            row[j] = lam * row[j] + weighted * phi[j]


def _spd_inverse(matrix: list[list[float]]) -> list[list[float]] | None:
    """``matrix``^-1 of a symmetric positive definite ``matrix`` (a new list), from its Cholesky factor L
    (M^-1 = L^-T L^-1); None where it is not positive definite."""
    n = len(matrix)
    lower = [0.0] * (n * n)
    if not _cholesky(matrix, [1.0] * n, 0.0, lower):
        return None
    inv_lower = [[0.0] * n for _ in range(n)]  # L^-1, lower triangular, by forward substitution
    for j in range(n):
        inv_lower[j][j] = 1.0 / lower[j * n + j]
        for i in range(j + 1, n):
            total = 0.0
            for k in range(j, i):
                total += lower[i * n + k] * inv_lower[k][j]
            inv_lower[i][j] = -total / lower[i * n + i]
    out = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            total = 0.0
            for k in range(i, n):
                total += inv_lower[k][i] * inv_lower[k][j]
            out[i][j] = out[j][i] = total
    return out


def _cholesky(matrix: list[list[float]], scale: list[float], shift: float, lower: list[float]) -> bool:
    """Whether S M S - shift*I is positive definite, S = diag(``scale``): its Cholesky factor, row-major into
    ``lower`` (n*n), exists."""
    n = len(matrix)
    for i in range(n):
        row, scale_i, base_i = matrix[i], scale[i], i * n
        for j in range(i + 1):
            s = row[j] * scale_i * scale[j]
            if i == j:
                s -= shift
            base_j = j * n
            for k in range(j):
                s -= lower[base_i + k] * lower[base_j + k]
            if i == j:
                if not s > 0.0:
                    return False
                lower[base_i + i] = math.sqrt(s)
            else:
                lower[base_i + j] = s / lower[base_j + j]
    return True


def _least_scaled_eigenvalue_above(matrix: list[list[float]], bound: float, scale: list[float],
                                   lower: list[float]) -> bool:
    """Whether D^-1/2 M D^-1/2 - bound*I is positive definite, D = diag(M): Cholesky succeeds.

    D^-1/2 M D^-1/2 has unit diagonal (the cosines between the regressor
    columns); its least eigenvalue is 0 when a column is a combination of
    the others, 1 when they are orthogonal.  ``scale`` (n) and ``lower``
    (n*n, row-major) are the caller's scratch, overwritten.
    """
    n = len(matrix)
    for i in range(n):
        d = matrix[i][i]
        if not d > 0.0:
            return False
        scale[i] = 1.0 / math.sqrt(d)
    return _cholesky(matrix, scale, bound, lower)
