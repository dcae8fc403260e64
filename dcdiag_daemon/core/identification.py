"""Identifying a drive's motor from a recorded run: least squares over the whole log.

The rows are ``core.regression``'s (the online estimator's own), here over
windows of ``WINDOW_TIME`` (the electrical equation) and of
``MECHANICAL_WINDOW_TIME`` (J and kfr), fitted all at once
(``core.least_squares``), each weighted by the variance the channels'
accuracies give it:

- the electrical equation gives theta_e = [R, L, kE] directly (it needs the
  armature voltage: a layout without ``frames.voltage`` cannot give them);
- the mechanical equation gives kM/J and kfr/J; with kE = kM (SI units, a
  permanent-magnet motor: the flux that induces the voltage makes the
  torque) J = kE/(kM/J) and kfr = (kfr/J)*J, their intervals by the delta
  method from the two fits, which share no reading noise that matters.

The current integral's quadrature error is a parameter of the mechanical
fit.  ``Window`` integrates I by the trapezoid rule over 1 ms steps, and
where the drive's current loop moves I within a step (each command step:
a ramp's start and end, a load step) the true integral differs from the
trapezoid's by up to T*|dI|/2, with a sign that follows the response's
shape, the same at every command step of the drive: not noise that
averages out.  Counted as c*T*(I_b - I_a) over a window, it enters the
electrical row as R*c*T*dI, indistinguishable from L*dI (the electrical fit
finds L' = L + R*c*T: +2 % on the x axis, +11 % on the 100 W servo), and the
mechanical row as (kM/J)*c*T*dI, which no other mechanical regressor
resembles.  So the mechanical fit carries beta = (kM/J)*c on the column
T*(I_b - I_a)/span (the speed, the integral of the current, sees the true
integral), and L = L' - R*T*beta/(kM/J), its interval by the delta method
over both fits, the mechanical one over the electrical fit's windows.  J and
kfr come from a mechanical fit over longer windows (``MECHANICAL_WINDOW_TIME``).

A reading's rounding to its signal's resolution q is not noise that
averages out either where nothing dithers it.  A drive reports U exactly,
rounded; a cruise's current is a few hundredths of an ampere, whose noise
(eq. 8, relative) is far below q = 0.01 A.  Over a cruise such a signal
holds still within one rounding step, and every reading of the cruise
carries the same rounding error, up to q/2 (on the x axis, 5 mV of the
0.14 V that R*I is at a cruise: R +0.1 %, ten times its interval, when
counted as q^2/12 per reading).  So a window's mean U and mean I get the
variance q^2/12 divided by the rounding levels their readings span (at most
the readings: a ramp's U crosses a level every step, and a noise above q
makes the readings cross levels as well), and the still windows (two levels
or fewer) on one level share one error, wherever they are in the log (a
machine's cycle comes back to the same cruise, and its U to the same
rounding): each of k such windows counts k times that variance, so that
together they weigh as one.

The load torque M is an unknown input.  A machine's load changes where it
cuts, and a cut is a stretch of constant command (a feed).  So the log is cut
into stretches where the planned speed omega* is held, and each stretch gets
a load of its own where the fit finds one (its estimate more than
``LOAD_SIGMAS`` standard errors from the rest's); the others share one
constant load with the ramps.  A window that straddles the end of a stretch
carries that stretch's load for the share of its steps inside it.

A parameter is *identified* when its 95 % interval is narrower than a
quarter of its tolerance band on either side (``BAND_SHARE``: the bands
``calibrate`` draws serviceable drives from): ``--write`` makes the value
found the centre of that band, so a value whose interval is wider could
move the band by more than a quarter of its width, and a serviceable
drive then calibrates as one at the edge of its band.  The rule is the
same for every parameter (R +-3.75 %, L +-2.5 %, kE = kM +-5 %, J +-10 %,
kfr +-37.5 % with the default bands).  An interval merely narrower than the
band (half of it) would not do more: it would write J at +-20 % and kfr
at +-75 %, and still not the 100 W servo's L of bench/identify.py, whose
+-7 % comes from telling L*dI from the trapezoid's error at L/R = 1.5
steps (docs/identify.md); that reason is the one given.  And only
when the fits it comes from describe the log: a fit whose residuals are
more than ``MISFIT`` times what the rows' variances allow has a model
error, not noise (a load that steps while the command is held, which the
loads per stretch cannot follow, a fault, a drive the model does not
describe).  Its intervals widen with the residual, but a model error biases
the values themselves: on the "cruise" preset, six loads within one held
stretch, kfr came out 4 to 11 times the truth inside an interval of +-37 %.
Every other parameter is reported with the reason, and never written.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError
from .criterion import Criterion, Verdict
from .estimator import Resolution
from .least_squares import CONFIDENCE, Fit, fit, t_quantile
from .profile import DriveProfile
from .regression import ChannelNoise, Window
from .sample import Sample
from .trajectory import preset_acceleration

WINDOW_TIME = 0.05
"""s per window of the electrical fit (and of the quadrature error's): a ramp's start and end in windows
of their own, so that each window's quadrature error follows its own change of current."""
MECHANICAL_WINDOW_TIME = 0.2
"""s per window of the fit that gives J and kfr: the speed readings' noise enters a mechanical row only
through its end readings, (omega_b - omega_a)/span, so a window four times longer carries a quarter of
it per unit of acceleration; what tells kfr from a load is a cruise's tiny deceleration (on the 100 W
servo 20 rad/s^2 against 1 rad/s of speed noise).  The integral form is exact over any length
(core.regression), and a load's share of a window is counted."""
BAND_SHARE = 0.25
"""An identified parameter's 95 % half-width is at most this share of its tolerance band's width."""
LOAD_SIGMAS = 5.0
"""A stretch of held command gets a load of its own when its load is this many standard errors from the rest."""
MIN_DURATION = 1.0
"""s of complete steps below which a log is too short to identify anything."""
MIN_WINDOWS = 20
HELD = 1e-3
"""rad/s: a planned speed that moves less than this from one step to the next is held."""
QUADRATURE = 3
"""The mechanical fit's column of the current integral's quadrature error (kM/J)*c; the loads follow it."""
FIRST_LOAD = QUADRATURE + 1
MISFIT = 3.0
"""A fit's normalised residual rms beyond which its equation does not describe the log (its parameters are
not identified).  Noise alone leaves about 1 (below 1 on the simulator's cnc logs); over thousands of rows, 3
is no chance but a model error (the "cruise" preset's load steps within one held stretch: 5 to 52)."""
CORRELATED = 0.99
"""|correlation| of two estimates beyond which the log cannot tell them apart."""

PARAMETERS = ("R", "L", "kE", "kM", "J", "kfr")
UNITS = {"R": "ohm", "L": "H", "kE": "V*s/rad", "kM": "N*m/A", "J": "kg*m^2", "kfr": "N*m*s/rad"}
BAND_OF = {"R": "R", "L": "L", "kE": "k", "kM": "k", "J": "J", "kfr": "kfr"}


class IdentificationError(DataError):
    """A log from which nothing can be identified: one line that says why."""


@dataclass(frozen=True)
class Steps:
    """A log's assembled steps as arrays (``Sample``'s fields)."""

    time: np.ndarray
    current: np.ndarray
    speed: np.ndarray
    planned_speed: np.ndarray
    voltage: np.ndarray
    continuous: np.ndarray

    @classmethod
    def from_samples(cls, samples: Sequence[Sample]) -> "Steps":
        def column(name: str) -> np.ndarray:
            return np.array([getattr(s, name) for s in samples], dtype=float)

        return cls(column("time"), column("current"), column("speed"), column("planned_speed"),
                   column("voltage"), np.array([s.continuous for s in samples], dtype=bool))

    def __len__(self) -> int:
        return int(self.time.size)


@dataclass(frozen=True)
class Estimate:
    """One parameter: the value found, its 95 % half-width, the profile's value, and the verdict."""

    name: str
    value: float
    half_width: float
    profile_value: float
    identified: bool
    reason: str = ""

    @property
    def unit(self) -> str:
        return UNITS[self.name]


@dataclass(frozen=True)
class Load:
    """A load torque found over a stretch of held command (s from the first step, N*m)."""

    start: float
    end: float
    torque: float
    half_width: float


@dataclass(frozen=True)
class Identification:
    estimates: tuple[Estimate, ...]
    electrical: Fit | None
    mechanical: Fit | None
    loads: tuple[Load, ...]
    duration: float
    steps: int
    windows: int
    window_time: float
    electrical_allowed_rms: float
    """The residual rms (V) that the channels' noise alone would leave; nan without voltage."""
    mechanical_allowed_rms: float
    largest_acceleration: float
    largest_current_rate: float
    speed_range: tuple[float, float]
    theta_mechanical: tuple[float, float, float] = field(default=(math.nan, math.nan, math.nan))
    """kM/J, kfr/J and the load shared by the stretches without one of their own (M/J)."""

    def estimate(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)

    def identified(self) -> dict[str, float]:
        """The values that may be written: identified ones only."""
        return {e.name: e.value for e in self.estimates if e.identified}


def identify(steps: Steps, profile: DriveProfile, resolution: Resolution | None = None,
             window_time: float = WINDOW_TIME, mechanical_window_time: float = MECHANICAL_WINDOW_TIME
             ) -> Identification:
    """R, L, kE, kM, J and kfr of the drive that ran ``steps``, with intervals and verdicts.

    ``resolution``: the steps of the log's signals, whose rounding is the
    readings' noise at zero (q/sqrt(12)) and, where nothing dithers it, an
    error shared by the readings of a still stretch (the module docstring).
    Raises IdentificationError when the log cannot carry an identification at all.
    """
    _check_usable(steps, profile)
    m = profile.motor
    q = resolution if resolution is not None else Resolution()
    length = max(1, int(round(window_time / profile.step)))
    noise = (ChannelNoise(profile.accuracy.current, q.current / math.sqrt(12.0)),
             ChannelNoise(profile.accuracy.speed, q.speed / math.sqrt(12.0)))
    holds = _holds(steps)
    rows = _rows(steps, length, profile.step, noise, holds, q)
    if rows.count < MIN_WINDOWS:
        raise IdentificationError(f"too short: {rows.count} windows of {length * profile.step * 1e3:g} ms of "
                                  f"continuous steps; identify needs at least {MIN_WINDOWS}")
    long_rows = _rows(steps, max(1, int(round(mechanical_window_time / profile.step))), profile.step, noise, holds, q)
    if long_rows.count < MIN_WINDOWS:  # a short log: its J and kfr from the short windows
        long_rows = rows
    has_voltage = bool(np.isfinite(rows.electrical_values).sum() >= MIN_WINDOWS)
    theta_e = (m.R, m.L, m.kE)
    theta_m = (m.kM / m.J, m.kfr / m.J)
    electrical = fit(rows.electrical, rows.electrical_values, rows.electrical_variances(theta_e)) \
        if has_voltage else None
    mechanical, load_holds = _fit_mechanical(long_rows, holds, long_rows.mechanical_variances(theta_m))
    # again with the rows' variances at the parameters found rather than the profile's
    if electrical is not None and np.all(np.isfinite(electrical.theta)):
        theta_e = tuple(float(v) for v in electrical.theta)
    if np.all(np.isfinite(mechanical.theta[:2])):
        theta_m = (float(mechanical.theta[0]), float(mechanical.theta[1]))
    electrical_variances = rows.electrical_variances(theta_e)
    mechanical_variances = long_rows.mechanical_variances(theta_m)
    if has_voltage:
        electrical = fit(rows.electrical, rows.electrical_values, electrical_variances)
    mechanical, load_holds = _fit_mechanical(long_rows, holds, mechanical_variances)
    # the quadrature error seen in the short windows, the electrical fit's own (its kM/J a by-product)
    quadrature = _fit_mechanical(rows, holds, rows.mechanical_variances(theta_m))[0] if long_rows is not rows \
        else mechanical

    largest_acceleration = float(np.max(np.abs(rows.mechanical_values)))
    rates = np.abs(np.diff(steps.current)) / profile.step
    largest_rate = float(np.max(rates[steps.continuous[1:]])) if len(steps) > 1 else 0.0
    estimates = _estimates(profile, electrical, mechanical, quadrature, largest_acceleration, largest_rate, steps)
    loads = []
    for column, hold in enumerate(load_holds, start=FIRST_LOAD):
        where = np.nonzero(holds.ids == hold)[0]
        j = profile.motor.J if not estimates[4].identified else estimates[4].value
        loads.append(Load(float(steps.time[where[0]] - steps.time[0]), float(steps.time[where[-1]] - steps.time[0]),
                          float(mechanical.theta[column] * j), float(mechanical.half_widths()[column] * j)))
    def allowed(variances) -> float:
        v = variances[np.isfinite(variances)]
        return float(np.sqrt(np.mean(v))) if v.size else math.nan

    return Identification(
        estimates=tuple(estimates), electrical=electrical, mechanical=mechanical, loads=tuple(loads),
        duration=float(steps.time[-1] - steps.time[0]), steps=len(steps), windows=rows.count,
        window_time=length * profile.step,
        electrical_allowed_rms=allowed(electrical_variances[np.isfinite(rows.electrical_values)])
        if has_voltage else math.nan,
        mechanical_allowed_rms=allowed(mechanical_variances),
        largest_acceleration=largest_acceleration, largest_current_rate=largest_rate,
        speed_range=(float(np.min(steps.speed)), float(np.max(steps.speed))),
        theta_mechanical=(float(mechanical.theta[0]), float(mechanical.theta[1]), float(mechanical.theta[2])),
    )


def _check_usable(steps: Steps, profile: DriveProfile) -> None:
    if len(steps) == 0:
        raise IdentificationError("no complete step of the drive in the log")
    finite = np.isfinite(steps.current) & np.isfinite(steps.speed) & np.isfinite(steps.planned_speed)
    if not finite.all():
        raise IdentificationError(f"{int((~finite).sum())} steps carry readings that are not finite numbers")
    duration = float(steps.time[-1] - steps.time[0])
    if duration < MIN_DURATION:
        raise IdentificationError(f"too short: {duration:.3g} s of steps; identify needs at least "
                                  f"{MIN_DURATION:g} s with moves")
    stall = longest_stall(steps, profile)
    if stall is not None:
        start, length = stall
        raise IdentificationError(f"a jam or a stall in the log: the drive is commanded to move and stands still "
                                  f"for {length * profile.step * 1e3:.0f} ms from +{start:.3f} s; identify needs "
                                  "a run of a serviceable drive")
    fastest = float(np.max(np.abs(steps.speed)))
    if fastest < profile.omega_min:
        raise IdentificationError(f"the drive never moved: the largest |speed| in the log is {fastest:.3g} rad/s, "
                                  f"below omega_min = {profile.omega_min:g} rad/s")


def longest_stall(steps: Steps, profile: DriveProfile) -> tuple[float, int] | None:
    """(start s from the first step, steps) of the longest stall, if it is long enough to raise a fault.

    A step is stalled as eq. 19 judges it (``Criterion.verdict``): commanded
    to move for two steps and standing still; it depends on no motor value,
    so an unidentified motor cannot fake it.  A stall counts once it lasts
    the ``raise_count`` steps that would raise the fault.
    """
    criterion = Criterion.from_profile(profile)
    best, best_start, run, run_start = 0, 0, 0, 0
    before = None
    for k, (w, planned, continuous) in enumerate(zip(steps.speed.tolist(), steps.planned_speed.tolist(),
                                                     steps.continuous.tolist())):
        if not continuous:
            before, run = None, 0
        if criterion.verdict(w, planned, before) is Verdict.STALLED:
            run_start = k if run == 0 else run_start
            run += 1
            if run > best:
                best, best_start = run, run_start
        else:
            run = 0
        before = planned
    if best < profile.decision.raise_count:
        return None
    return float(steps.time[best_start] - steps.time[0]), best


@dataclass(frozen=True)
class _Holds:
    ids: np.ndarray
    """Per step interval k (from t_k to t_k+1): the stretch of held command it belongs to, -1 on a ramp."""
    count: int


def _holds(steps: Steps) -> _Holds:
    w = steps.planned_speed
    held = np.zeros(len(steps), dtype=bool)
    held[1:] = (np.abs(np.diff(w)) <= HELD) & steps.continuous[1:]
    starts = held & ~np.concatenate(([False], held[:-1]))
    ids = np.where(held, np.cumsum(starts) - 1, -1)
    return _Holds(ids, int(starts.sum()))


@dataclass(frozen=True)
class _Rows:
    count: int
    step: float
    electrical: np.ndarray
    electrical_values: np.ndarray
    electrical_forms: np.ndarray
    """(windows, 4): A, B, C, D of the noise variance R^2*A + L^2*B + 2*R*L*C + kE^2*D (``Window``'s)."""
    voltage_rounding: np.ndarray
    mechanical: np.ndarray
    mechanical_values: np.ndarray
    mechanical_forms: np.ndarray
    """(windows, 4): V, N, M, C of the noise variance V + a^2*N + b^2*M + 2*b*C, a = kM/J, b = kfr/J."""
    hold_share: np.ndarray
    """(windows, holds): the share of each window's step intervals in each stretch of held command."""

    def electrical_variances(self, theta: Sequence[float]) -> np.ndarray:
        r, l, ke = theta
        f = self.electrical_forms
        return r * r * f[:, 0] + l * l * f[:, 1] + 2.0 * r * l * f[:, 2] + ke * ke * f[:, 3] + self.voltage_rounding

    def mechanical_variances(self, theta: Sequence[float]) -> np.ndarray:
        a, b = theta
        f = self.mechanical_forms
        return f[:, 0] + a * a * f[:, 1] + b * b * f[:, 2] + 2.0 * b * f[:, 3]


def _rows(steps: Steps, length: int, step: float, noise: tuple[ChannelNoise, ChannelNoise], holds: _Holds,
          resolution: Resolution) -> _Rows:
    """The windows' rows, and their noise variances as quadratic forms in the parameters (one pass of the log).

    ``Window``'s variances are quadratic in theta; their coefficients come
    from evaluating them at unit and sum vectors, so that the fit can weigh
    the rows at any theta without a second pass.
    """
    window = Window(length, step, noise[0], noise[1])
    current, speed, voltage = steps.current.tolist(), steps.speed.tolist(), steps.voltage.tolist()
    continuous = steps.continuous.tolist()
    e_rows, e_values, e_forms, m_rows, m_values, m_forms, ends = [], [], [], [], [], [], []
    for k in range(len(current)):
        if window.push(current[k], speed[k], voltage[k], continuous[k]):
            e_rows.append(window.electrical_regressors)
            e_values.append(window.electrical_value)
            ev = window.electrical_variance
            a, b, d = ev((1.0, 0.0, 0.0)), ev((0.0, 1.0, 0.0)), ev((0.0, 0.0, 1.0))
            e_forms.append((a, b, 0.5 * (ev((1.0, 1.0, 0.0)) - a - b), d))
            m_rows.append(window.mechanical_regressors)
            m_values.append(window.mechanical_value)
            mv = window.mechanical_variance
            v, plus, minus = mv((0.0, 0.0)), mv((0.0, 1.0)), mv((0.0, -1.0))
            m_forms.append((v, mv((1.0, 0.0)) - v, 0.5 * (plus + minus) - v, 0.25 * (plus - minus)))
            ends.append(k)
    count = len(ends)
    share = np.zeros((count, holds.count))
    intervals = np.asarray(ends, dtype=int).reshape(count, 1) - np.arange(length, 0, -1)[None, :]  # each window's k
    # the rounding shared by still readings, beyond what the windows count (q^2/12 per reading, independent)
    voltage_rounding = _rounding_variances(steps.voltage[intervals], resolution.voltage)
    current_rounding = np.maximum(_rounding_variances(steps.current[intervals], resolution.current)
                                  - resolution.current**2 / 12.0 / length, 0.0)
    if count and holds.count:
        ids = holds.ids[intervals]
        for j in range(holds.count):
            share[:, j] = (ids == j).mean(axis=1)
    e_forms_array = np.array(e_forms).reshape(count, 4)
    e_forms_array[:, 0] += current_rounding  # R^2 times the mean current's
    m_forms_array = np.array(m_forms).reshape(count, 4)
    m_forms_array[:, 1] += current_rounding  # (kM/J)^2 times it
    return _Rows(count, step, np.array(e_rows).reshape(count, 3), np.array(e_values), e_forms_array,
                 voltage_rounding, np.array(m_rows).reshape(count, 3), np.array(m_values), m_forms_array, share)


def _rounding_variances(readings: np.ndarray, resolution: float) -> np.ndarray:
    """The variance of each window's mean reading (``readings``: windows x steps) from rounding to ``resolution``.

    See the module docstring: q^2/12 over the levels a window spans (at most
    its readings), times the number of still windows on its level.
    """
    count, n = readings.shape
    if resolution <= 0.0 or count == 0:
        return np.zeros(count)
    with np.errstate(invalid="ignore"):
        low, high = np.nanmin(readings, axis=1), np.nanmax(readings, axis=1)
    levels = np.clip(np.nan_to_num((high - low) / resolution, nan=0.0) + 1.0, 1.0, float(n))
    variance = resolution * resolution / 12.0 / levels
    still = levels < 2.5
    level = np.round(np.nan_to_num(low) / resolution)
    sharing = np.ones(count)
    if still.any():
        _, group, size = np.unique(level[still], return_inverse=True, return_counts=True)
        sharing[still] = size[group]
    return variance * sharing


def _fit_mechanical(rows: _Rows, holds: _Holds, variances: np.ndarray) -> tuple[Fit, list[int]]:
    """The mechanical fit with a load per stretch of held command that needs one; those stretches' ids.

    Its columns: kM/J, kfr/J, the shared load M/J, the quadrature error
    (``QUADRATURE``, see the module docstring), then the chosen loads.
    """
    present = [j for j in range(holds.count) if rows.hold_share[:, j].any()]
    quadrature = rows.step * rows.electrical[:, 1:2]  # T*(I_b - I_a)/span
    chosen = present
    for _ in range(5):
        phi = np.column_stack([rows.mechanical, quadrature] + [-rows.hold_share[:, j] for j in chosen])
        result = fit(phi, rows.mechanical_values, variances)
        t = np.abs(result.theta[FIRST_LOAD:]) / result.standard_errors[FIRST_LOAD:]
        kept = [j for j, tj in zip(chosen, t) if tj > LOAD_SIGMAS]
        if kept == chosen:
            return result, chosen
        chosen = kept
    phi = np.column_stack([rows.mechanical, quadrature] + [-rows.hold_share[:, j] for j in chosen])
    return fit(phi, rows.mechanical_values, variances), chosen


def _estimates(profile: DriveProfile, electrical: Fit | None, mechanical: Fit, quadrature: Fit,
               largest_acceleration: float, largest_rate: float, steps: Steps) -> list[Estimate]:
    m, bands = profile.motor, profile.tolerances
    dof = min(mechanical.rows - mechanical.theta.size, electrical.rows - 3 if electrical is not None else math.inf)
    z = t_quantile(0.5 + CONFIDENCE / 2.0, float(max(dof, 1)))
    values: dict[str, tuple[float, float]] = {}  # name -> (value, standard error)
    quadrature_share = math.nan  # of L's variance: the quadrature error's (``_without_quadrature``)
    a, b = float(mechanical.theta[0]), float(mechanical.theta[1])
    cov_m = mechanical.covariance
    if electrical is not None:
        for i, name in enumerate(("R", "L", "kE")):
            values[name] = (float(electrical.theta[i]), float(electrical.standard_errors[i]))
        values["kM"] = values["kE"]
        l_value, l_error, quadrature_share = _without_quadrature(electrical, quadrature, profile.step)
        values["L"] = (l_value, l_error)
    if "kE" in values:
        ke, se_ke = values["kE"]
        j = ke / a
        rel_j2 = (se_ke / ke) ** 2 + cov_m[0, 0] / a**2
        values["J"] = (j, abs(j) * math.sqrt(rel_j2) if math.isfinite(rel_j2) else math.inf)
        kfr = b * j
        rel_k2 = cov_m[1, 1] / b**2 + rel_j2 - 2.0 * cov_m[0, 1] / (a * b) if b != 0.0 else math.inf
        values["kfr"] = (kfr, abs(kfr) * math.sqrt(rel_k2) if math.isfinite(rel_k2) and rel_k2 >= 0 else math.inf)
    equations = {"electrical": electrical, "mechanical": mechanical, "mechanical (50 ms windows)": quadrature}
    sources = {"R": ("electrical",), "kE": ("electrical",), "kM": ("electrical",),
               "L": ("electrical", "mechanical (50 ms windows)"), "J": ("electrical", "mechanical"),
               "kfr": ("electrical", "mechanical")}
    out = []
    for name in PARAMETERS:
        current = float(getattr(m, name))
        low, high = getattr(bands, BAND_OF[name])
        limit = BAND_SHARE * (high - low)
        if name not in values:
            out.append(Estimate(name, math.nan, math.inf, current, False, _no_voltage(name)))
            continue
        value, se = values[name]
        half = float(z * se) if math.isfinite(se) else math.inf
        misfit = next((_misfit(name, label, fitted) for label in sources[name]
                       if (fitted := equations[label]) is not None and not fitted.normalised_rms <= MISFIT), "")
        ok = (not misfit and math.isfinite(value) and value > 0.0 and math.isfinite(half)
              and half <= limit * abs(value))
        reason = "" if ok else misfit or _reason(name, value, half, limit, profile, electrical, mechanical,
                                                 largest_acceleration, largest_rate, steps, quadrature_share)
        out.append(Estimate(name, value, half, current, ok, reason))
    return out


def _misfit(name: str, label: str, result: Fit) -> str:
    return (f"{name}: the {label} equation does not fit this log: its residual rms is {result.normalised_rms:.3g} "
            f"times what the channels' accuracies allow (identify needs at most {MISFIT:g}); a load that changes "
            "while the command is held (each stretch of held command gets one load), a fault, or a drive the "
            "model does not describe; record a move whose load changes only where the command does")


def _without_quadrature(electrical: Fit, mechanical: Fit, step: float) -> tuple[float, float, float]:
    """L, its standard error and the share of its variance that is the mechanical fit's, from the electrical
    fit's L' = L + R*T*c and a mechanical fit's beta = (kM/J)*c over the same windows.

    L = L' - R*T*beta/a (a = kM/J); its variance by the delta method, the
    two fits taken as independent (they share the current readings, whose
    noise is a small part of either's error).
    """
    r, l_apparent = float(electrical.theta[0]), float(electrical.theta[1])
    a, beta = float(mechanical.theta[0]), float(mechanical.theta[QUADRATURE])
    value = l_apparent - r * step * beta / a
    grad_e = np.array([-step * beta / a, 1.0])  # d L / d (R, L')
    grad_m = np.array([r * step * beta / a**2, -r * step / a])  # d L / d (a, beta)
    cov_e = electrical.covariance[np.ix_([0, 1], [0, 1])]
    cov_m = mechanical.covariance[np.ix_([0, QUADRATURE], [0, QUADRATURE])]
    from_mechanical = float(grad_m @ cov_m @ grad_m)
    variance = float(grad_e @ cov_e @ grad_e) + from_mechanical
    if not (math.isfinite(variance) and variance >= 0.0):
        return value, math.inf, math.nan
    return value, math.sqrt(variance), from_mechanical / variance if variance > 0.0 else math.nan


def _no_voltage(name: str) -> str:
    if name in ("R", "L", "kE"):
        return f"{name} needs the armature voltage: the profile's layout has no frames.voltage"
    return (f"{name} needs kM, which only kE gives (kE = kM), and kE needs the armature voltage: "
            "the profile's layout has no frames.voltage")


def _correlation(result: Fit, i: int, j: int) -> float:
    c = result.covariance
    if not (math.isfinite(c[i, i]) and math.isfinite(c[j, j])) or c[i, i] <= 0 or c[j, j] <= 0:
        return 1.0
    return float(c[i, j] / math.sqrt(c[i, i] * c[j, j]))


def _reason(name: str, value: float, half: float, limit: float, profile: DriveProfile, electrical: Fit | None,
            mechanical: Fit, largest_acceleration: float, largest_rate: float, steps: Steps,
            quadrature_share: float = math.nan) -> str:
    spread = ("undetermined" if not math.isfinite(half) or not math.isfinite(value) or value == 0
              else f"+-{100 * half / abs(value):.3g} %")
    need = (f"its 95 % interval is {spread}, identify needs +-{100 * limit:.3g} % (a quarter of its tolerance band: "
            "a value less certain would move the band calibrate draws serviceable drives from by more than a quarter "
            "of its width)")
    if name in ("R", "kE") and electrical is not None and abs(_correlation(electrical, 0, 2)) > CORRELATED:
        return ("R and kE cannot be told apart at one constant speed: current and speed vary together in this log "
                f"({need}); move at several speeds, or under a changing load")
    if name == "L":
        tau = value / electrical.theta[0] if electrical is not None and electrical.theta[0] > 0 else math.nan
        split = (f"; {100 * quadrature_share:.0f} % of its variance is the quadrature term's, the trapezoid's error "
                 "R*c*T*dI that looks like L*dI where the current settles within a step or two"
                 if math.isfinite(quadrature_share) else "")
        return (f"L needs changes of current, resolved in time: the largest |dI/dt| in this log is "
                f"{largest_rate:.3g} A/s and L/R is {tau * 1e3:.3g} ms, {tau / profile.step:.2g} steps ({need}{split}); "
                "record ramps, whose starts and ends step the current, at a step T well below L/R")
    if name in ("J", "kM") or (name == "kfr" and abs(_correlation(mechanical, 0, 1)) > CORRELATED):
        accel = preset_acceleration(profile)
        rel = half / abs(value) if math.isfinite(half) and value else math.inf
        wanted = largest_acceleration * rel / limit if math.isfinite(rel) else accel
        wanted = min(max(wanted, largest_acceleration), accel) if math.isfinite(wanted) else accel
        return (f"{name} needs accelerations: the largest |d omega/dt| in this log is {largest_acceleration:.3g} "
                f"rad/s^2 ({need}); move the axis with ramps of at least {wanted:.3g} rad/s^2 (half the profile's "
                "current-limited acceleration kM*I_max/J is "
                f"{accel:.3g} rad/s^2)")
    if name == "kfr":
        low, high = float(np.min(steps.speed)), float(np.max(steps.speed))
        return (f"kfr needs cruises at different speeds: the speed in this log spans {low:.3g} to {high:.3g} rad/s "
                f"({need}); cruise longer, in both directions")
    return f"{name}: {need}"


def predict(steps: Steps, result: Identification, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The current and speed the identified model predicts from the measured voltage and current.

    The current from the electrical equation driven by the measured U and
    omega; the speed from the mechanical one driven by the measured I (with
    the loads found), each restarted from the reading at a gap.  Exact
    over a step for U and I held: I+ = e*I + (1 - e)/R*(U - kE*omega).
    nan where an equation's parameters are not known.
    """
    n = len(steps)
    current = np.full(n, np.nan)
    speed = np.full(n, np.nan)
    values = {e.name: e.value for e in result.estimates}
    r, l, ke = values["R"], values["L"], values["kE"]
    if all(math.isfinite(v) and v > 0 for v in (r, l, ke)):
        decay = math.exp(-step * r / l)
        i = float(steps.current[0])
        for k in range(n):
            if not steps.continuous[k] or not math.isfinite(i):
                i = float(steps.current[k])
            current[k] = i
            if k + 1 < n:
                w = 0.5 * (steps.speed[k] + steps.speed[k + 1])
                i = decay * i + (1.0 - decay) / r * (float(steps.voltage[k]) - ke * w)
    a, b, c = result.theta_mechanical
    if all(math.isfinite(v) for v in (a, b, c)):
        load = np.full(n, c)
        jv = values["J"] if math.isfinite(values["J"]) else result.estimate("J").profile_value
        for found in result.loads:
            inside = (steps.time - steps.time[0] >= found.start) & (steps.time - steps.time[0] <= found.end)
            load[inside] = found.torque / jv
        decay = math.exp(-b * step) if b > 0 else 1.0
        gain = (1.0 - decay) / b if b > 0 else step
        w = float(steps.speed[0])
        for k in range(n):
            if not steps.continuous[k]:
                w = float(steps.speed[k])
            speed[k] = w
            if k + 1 < n:
                i = 0.5 * (steps.current[k] + steps.current[k + 1])
                w = decay * w + gain * (a * i - load[k])
    return current, speed
