"""Identifying a drive's motor from a recorded run: least squares over the whole log.

The rows are ``core.regression``'s (the online estimator's own), here over
windows of ``WINDOW_TIME`` and fitted all at once (``core.least_squares``),
each weighted by the variance the channels' accuracies give it:

- the electrical equation gives theta_e = [R, L, kE] directly (it needs the
  armature voltage: a layout without ``frames.voltage`` cannot give them);
- the mechanical equation gives kM/J and kfr/J; with kE = kM (SI units, a
  permanent-magnet motor: the flux that induces the voltage makes the
  torque) J = kE/(kM/J) and kfr = (kfr/J)*J, their intervals by the delta
  method from the two fits, which share no reading noise that matters.

The load torque M is an unknown input.  A machine's load changes where it
cuts, and a cut is a stretch of constant command (a feed).  So the log is cut
into stretches where the planned speed omega* is held, and each stretch gets
a load of its own where the fit finds one (its estimate more than
``LOAD_SIGMAS`` standard errors from the rest's); the others share one
constant load with the ramps.  A window that straddles the end of a stretch
carries that stretch's load for the share of its steps inside it.

A parameter is *identified* when its 95 % interval is narrower than a
quarter of its tolerance band on either side (``BAND_SHARE``: the bands
``calibrate`` draws serviceable drives from): a value less certain than
that cannot tell a serviceable drive from the edge of its band.  Every
other parameter is reported with the reason, and never written.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError
from .criterion import Criterion, Verdict
from .least_squares import CONFIDENCE, Fit, fit, t_quantile
from .profile import DriveProfile
from .regression import ChannelNoise, Window
from .sample import Sample
from .trajectory import preset_acceleration

WINDOW_TIME = 0.05
"""s per window: long, so that a cruise's speed difference beats the speed noise; the integral form is
exact over any length (core.regression), and a load's share of a window is counted."""
BAND_SHARE = 0.25
"""An identified parameter's 95 % half-width is at most this share of its tolerance band's width."""
LOAD_SIGMAS = 5.0
"""A stretch of held command gets a load of its own when its load is this many standard errors from the rest."""
MIN_DURATION = 1.0
"""s of complete steps below which a log is too short to identify anything."""
MIN_WINDOWS = 20
HELD = 1e-3
"""rad/s: a planned speed that moves less than this from one step to the next is held."""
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


def identify(steps: Steps, profile: DriveProfile, current_floor: float = 0.0, speed_floor: float = 0.0,
             window_time: float = WINDOW_TIME) -> Identification:
    """R, L, kE, kM, J and kfr of the drive that ran ``steps``, with intervals and verdicts.

    ``current_floor`` and ``speed_floor`` are the readings' noise at zero
    (the signals' resolution / sqrt(12)).  Raises IdentificationError when
    the log cannot carry an identification at all.
    """
    _check_usable(steps, profile)
    m = profile.motor
    length = max(1, int(round(window_time / profile.step)))
    noise = (ChannelNoise(profile.accuracy.current, current_floor), ChannelNoise(profile.accuracy.speed, speed_floor))
    holds = _holds(steps)
    theta_e = (m.R, m.L, m.kE)
    theta_m = (m.kM / m.J, m.kfr / m.J, 0.0)
    rows = _rows(steps, length, profile.step, noise, theta_e, theta_m, holds)
    if rows.count < MIN_WINDOWS:
        raise IdentificationError(f"too short: {rows.count} windows of {length * profile.step * 1e3:g} ms of "
                                  f"continuous steps; identify needs at least {MIN_WINDOWS}")
    has_voltage = bool(np.isfinite(rows.electrical_values).sum() >= MIN_WINDOWS)
    electrical = fit(rows.electrical, rows.electrical_values, rows.electrical_variances) if has_voltage else None
    mechanical, load_holds = _fit_mechanical(rows, holds)
    # second pass: the rows' variances at the parameters found rather than the profile's
    if electrical is not None and np.all(np.isfinite(electrical.theta)):
        theta_e = tuple(float(v) for v in electrical.theta)
    if np.all(np.isfinite(mechanical.theta[:3])):
        theta_m = (float(mechanical.theta[0]), float(mechanical.theta[1]), 0.0)
    rows = _rows(steps, length, profile.step, noise, theta_e, theta_m, holds)
    if has_voltage:
        electrical = fit(rows.electrical, rows.electrical_values, rows.electrical_variances)
    mechanical, load_holds = _fit_mechanical(rows, holds)

    largest_acceleration = float(np.max(np.abs(rows.mechanical_values)))
    rates = np.abs(np.diff(steps.current)) / profile.step
    largest_rate = float(np.max(rates[steps.continuous[1:]])) if len(steps) > 1 else 0.0
    estimates = _estimates(profile, electrical, mechanical, largest_acceleration, largest_rate, steps)
    loads = []
    for column, hold in enumerate(load_holds, start=3):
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
        electrical_allowed_rms=allowed(rows.electrical_variances[np.isfinite(rows.electrical_values)])
        if has_voltage else math.nan,
        mechanical_allowed_rms=allowed(rows.mechanical_variances),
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
    electrical: np.ndarray
    electrical_values: np.ndarray
    electrical_variances: np.ndarray
    mechanical: np.ndarray
    mechanical_values: np.ndarray
    mechanical_variances: np.ndarray
    hold_share: np.ndarray
    """(windows, holds): the share of each window's step intervals in each stretch of held command."""


def _rows(steps: Steps, length: int, step: float, noise: tuple[ChannelNoise, ChannelNoise],
          theta_e: Sequence[float], theta_m: Sequence[float], holds: _Holds) -> _Rows:
    window = Window(length, step, noise[0], noise[1])
    current, speed, voltage = steps.current.tolist(), steps.speed.tolist(), steps.voltage.tolist()
    continuous = steps.continuous.tolist()
    e_rows, e_values, e_vars, m_rows, m_values, m_vars, ends = [], [], [], [], [], [], []
    for k in range(len(current)):
        if window.push(current[k], speed[k], voltage[k], continuous[k]):
            e_rows.append(window.electrical_regressors)
            e_values.append(window.electrical_value)
            e_vars.append(window.electrical_variance(theta_e))
            m_rows.append(window.mechanical_regressors)
            m_values.append(window.mechanical_value)
            m_vars.append(window.mechanical_variance(theta_m))
            ends.append(k)
    count = len(ends)
    share = np.zeros((count, holds.count))
    if count and holds.count:
        intervals = np.asarray(ends)[:, None] - np.arange(length, 0, -1)[None, :]  # the intervals k of each window
        ids = holds.ids[intervals]
        for j in range(holds.count):
            share[:, j] = (ids == j).mean(axis=1)
    return _Rows(count, np.array(e_rows).reshape(count, 3), np.array(e_values), np.array(e_vars),
                 np.array(m_rows).reshape(count, 3), np.array(m_values), np.array(m_vars), share)


def _fit_mechanical(rows: _Rows, holds: _Holds) -> tuple[Fit, list[int]]:
    """The mechanical fit with a load per stretch of held command that needs one; those stretches' ids."""
    present = [j for j in range(holds.count) if rows.hold_share[:, j].any()]
    chosen = present
    for _ in range(5):
        phi = np.column_stack([rows.mechanical] + [-rows.hold_share[:, j] for j in chosen])
        result = fit(phi, rows.mechanical_values, rows.mechanical_variances)
        t = np.abs(result.theta[3:]) / result.standard_errors[3:]
        kept = [j for j, tj in zip(chosen, t) if tj > LOAD_SIGMAS]
        if kept == chosen:
            return result, chosen
        chosen = kept
    phi = np.column_stack([rows.mechanical] + [-rows.hold_share[:, j] for j in chosen])
    return fit(phi, rows.mechanical_values, rows.mechanical_variances), chosen


def _estimates(profile: DriveProfile, electrical: Fit | None, mechanical: Fit, largest_acceleration: float,
               largest_rate: float, steps: Steps) -> list[Estimate]:
    m, bands = profile.motor, profile.tolerances
    dof = min(mechanical.rows - mechanical.theta.size, electrical.rows - 3 if electrical is not None else math.inf)
    z = t_quantile(0.5 + CONFIDENCE / 2.0, float(max(dof, 1)))
    values: dict[str, tuple[float, float]] = {}  # name -> (value, standard error)
    if electrical is not None:
        for i, name in enumerate(("R", "L", "kE")):
            values[name] = (float(electrical.theta[i]), float(electrical.standard_errors[i]))
        values["kM"] = values["kE"]
    a, b = float(mechanical.theta[0]), float(mechanical.theta[1])
    cov_m = mechanical.covariance
    if "kE" in values:
        ke, se_ke = values["kE"]
        j = ke / a
        rel_j2 = (se_ke / ke) ** 2 + cov_m[0, 0] / a**2
        values["J"] = (j, abs(j) * math.sqrt(rel_j2) if math.isfinite(rel_j2) else math.inf)
        kfr = b * j
        rel_k2 = cov_m[1, 1] / b**2 + rel_j2 - 2.0 * cov_m[0, 1] / (a * b) if b != 0.0 else math.inf
        values["kfr"] = (kfr, abs(kfr) * math.sqrt(rel_k2) if math.isfinite(rel_k2) and rel_k2 >= 0 else math.inf)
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
        ok = math.isfinite(value) and value > 0.0 and math.isfinite(half) and half <= limit * abs(value)
        reason = "" if ok else _reason(name, value, half, limit, profile, electrical, mechanical,
                                       largest_acceleration, largest_rate, steps)
        out.append(Estimate(name, value, half, current, ok, reason))
    return out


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
            mechanical: Fit, largest_acceleration: float, largest_rate: float, steps: Steps) -> str:
    spread = ("undetermined" if not math.isfinite(half) or not math.isfinite(value) or value == 0
              else f"+-{100 * half / abs(value):.3g} %")
    need = f"its 95 % interval is {spread}, identify needs +-{100 * limit:.3g} % (a quarter of its tolerance band)"
    if name in ("R", "kE") and electrical is not None and abs(_correlation(electrical, 0, 2)) > CORRELATED:
        return ("R and kE cannot be told apart at one constant speed: current and speed vary together in this log "
                f"({need}); move at several speeds, or under a changing load")
    if name == "L":
        return (f"L needs changes of current: the largest |dI/dt| in this log is {largest_rate:.3g} A/s ({need}); "
                "record ramps, whose starts and ends step the current")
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
