"""Choosing gamma by simulation, as the paper prescribes, and the detection table.

The paper (eq. 19) picks gamma "by modelling the state matrix for cases when
the parameters of matrix A exit from the space of realizable values of a
working object".  ``calibrate`` does that for one profile:

* the **serviceable space**: runs of a drive whose true parameters are drawn
  within tolerance bands (``Tolerances``) around the profile's motor, playing
  the profile's trajectory preset over and over, with the sensor noise of
  eq. 8 (the simulator's);
* the **faulty space**: the same, with one fault of the catalogue at a
  graded severity outside the bands (``default_fault_cases``), starting at
  a random time of the run;
* every run is judged as the live daemon judges it (``judge``: the
  verdicts and eq. 19 values of ``Criterion.evaluate_array`` with the
  previous step's plan, then the ``Debouncer``'s m-of-n raise and
  n-in-a-row clear over the judged steps, ``debounce``);
* gamma is put between the two: by default the largest gamma at which no
  serviceable run raises, less a margin; or the gamma that meets a target
  false-alarm rate over the serviceable runs.

The fact that makes this cheap: a step fails where its value is <= gamma, so
with m-of-n debounce a run raises at gamma iff gamma >= c_run, where c_run
is the least, over the windows of ``window`` consecutive judged steps (and
the shorter windows at the start, which the debouncer judges too), of the
m-th smallest value in the window (``window_threshold``).  The no-false-alarm
bound is the least c_run of the serviceable runs; a faulty run is caught at
gamma iff gamma >= its c_run counted over the windows that end after the
fault's onset.  The detection table itself is then computed at the chosen
gamma with the exact debouncer (``debounce``), so that a raise before the
onset, or an alarm still active at it, is counted as the daemon would.

Reproducibility: run i of the serviceable runs draws everything (its
parameters and its noise) from ``SeedSequence(seed, spawn_key=(0, i))``,
run j of fault case c from ``SeedSequence(seed, spawn_key=(1, c, j))``; the
runs are simulated in batches whose composition depends only on the run
length (``batch_size``), so the result does not depend on the number of
worker processes.  Memory stays bounded: a batch keeps only the measured
speed of its runs, at most CHUNK_STEPS values, and asks the simulator for
TIME_CHUNK steps at a time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .criterion import Criterion, Verdict, previous_plan
from .faults import Fault
from .profile import DecisionSettings, DriveProfile, MotorParameters
from .simulator import DriveSimulator
from .trajectory import Trajectory, preset

DEFAULT_RUNS = 1000
"""Runs in all: HEALTHY_SHARE of them serviceable, the rest spread over the fault cases."""
HEALTHY_SHARE = 0.5
DEFAULT_DURATION = 10.0
"""Seconds of each run."""
DEFAULT_MARGIN = 0.1
"""The default gamma lies below the least serviceable c_run by this share of it (see ``choose_gamma``)."""
MIN_RUNS_PER_CASE = 2
CHUNK_RUNS = 250
"""Runs simulated in one batch (one worker task): wide enough for numpy, small enough for memory."""
CHUNK_STEPS = 2_500_000
"""At most this many run-steps in one batch (250 runs of 10 s at 1 ms): longer runs, narrower batches."""
TIME_CHUNK = 1000
"""Telemetry steps asked of the simulator at once; only the speed is kept."""
ONSET_WINDOW = (0.1, 0.5)
"""A fault starts at a time drawn uniformly within these shares of the run's duration."""
GAMMA_DIGITS = 3
"""gamma is rounded down to this many significant digits, the value written into a profile."""


class CalibrationError(ValueError):
    """The serviceable and faulty spaces cannot be separated as asked."""


# ---------------------------------------------------------------------------
# The serviceable space


@dataclass(frozen=True)
class Tolerances:
    """Bands of the true parameters of a serviceable drive, as factors of the profile's motor.

    Each factor is drawn uniformly within its band, independently per run:
    R within ``R`` times the warm-up rise 1 + ``copper_tempco`` * dT, dT
    uniform in [0, ``warm_up``] K (copper: 0.393 %/K; 40 K gives +15.7 %);
    L within ``L``; kE = kM within ``k`` (one draw for both: one flux);
    J within ``J``; kfr log-uniformly within ``kfr``.
    """

    R: tuple[float, float] = (0.925, 1.075)
    copper_tempco: float = 0.00393
    warm_up: float = 40.0
    L: tuple[float, float] = (0.95, 1.05)
    k: tuple[float, float] = (0.9, 1.1)
    J: tuple[float, float] = (0.8, 1.2)
    kfr: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name in ("R", "L", "k", "J", "kfr"):
            low, high = getattr(self, name)
            if not (0.0 < low <= high and math.isfinite(high)):
                raise ValueError(f"tolerance band {name} must be 0 < low <= high; got {(low, high)}")
        if not (self.copper_tempco >= 0.0 and self.warm_up >= 0.0):
            raise ValueError("copper_tempco and warm_up must be >= 0")

    def draw(self, motor: MotorParameters, rng: np.random.Generator) -> MotorParameters:
        """One serviceable drive: the six draws in a fixed order from ``rng``."""
        r = rng.uniform(*self.R) * (1.0 + self.copper_tempco * rng.uniform(0.0, self.warm_up))
        l_factor = rng.uniform(*self.L)
        k = rng.uniform(*self.k)
        j = rng.uniform(*self.J)
        kfr = math.exp(rng.uniform(math.log(self.kfr[0]), math.log(self.kfr[1])))
        return MotorParameters(R=motor.R * r, L=motor.L * l_factor, kE=motor.kE * k, kM=motor.kM * k,
                               J=motor.J * j, kfr=motor.kfr * kfr)

    BANDS = ("R", "L", "k", "J", "kfr")

    @classmethod
    def from_mapping(cls, data: dict) -> "Tolerances":
        """Tolerances from a profile's ``calibration:`` mapping; absent keys keep their defaults.

        Bands are [low, high] factors; ``copper_tempco`` (1/K) and ``warm_up`` (K) numbers.
        A ValueError names the key.
        """
        if not isinstance(data, dict):
            raise ValueError(f"calibration: expected a mapping, got {data!r}")
        known = cls.BANDS + ("copper_tempco", "warm_up")
        values = {}
        for key, value in data.items():
            if key not in known:
                raise ValueError(f"calibration.{key}: unknown key; expected one of: {', '.join(known)}")
            if key in cls.BANDS:
                if (not isinstance(value, (list, tuple)) or len(value) != 2
                        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
                    raise ValueError(f"calibration.{key}: expected [low, high] factors, got {value!r}")
                values[key] = (float(value[0]), float(value[1]))
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"calibration.{key}: expected a number, got {value!r}")
                values[key] = float(value)
        try:
            return cls(**values)
        except ValueError as err:
            raise ValueError(f"calibration: {err}") from None

    def describe(self) -> dict:
        return {
            "R": f"x{self.R[0]:g}..x{self.R[1]:g}, times 1 + {self.copper_tempco * 100:g} %/K x 0..{self.warm_up:g} K",
            "L": f"x{self.L[0]:g}..x{self.L[1]:g}",
            "kE = kM": f"x{self.k[0]:g}..x{self.k[1]:g} (one draw)",
            "J": f"x{self.J[0]:g}..x{self.J[1]:g}",
            "kfr": f"x{self.kfr[0]:g}..x{self.kfr[1]:g} (log-uniform)",
        }


# ---------------------------------------------------------------------------
# The faulty space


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


# ---------------------------------------------------------------------------
# Judging, as the live daemon judges


def judge(criterion: Criterion, speed: np.ndarray, planned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(judged mask, eq. 19 values) of consecutive steps of one or many runs.

    ``speed`` (..., steps) is omega^(k), ``planned`` (steps,) omega*(k+1).
    The previous step's plan omega*(k) enters STARTING as the live detector
    passes it; the first step has none (``previous_plan``).
    """
    planned = np.asarray(planned, dtype=float)
    verdicts, values = criterion.evaluate_array(speed, planned, previous_plan(planned))
    return verdicts <= Verdict.STALLED, values


def _window_counts(below: np.ndarray, window: int) -> np.ndarray:
    """Element j: how many of below[max(0, j - window + 1) : j + 1] are True."""
    c = np.concatenate((np.zeros(window, dtype=np.int64), np.cumsum(below, dtype=np.int64)))
    return c[window:] - c[:-window]


def window_threshold(values: np.ndarray, window: int, raise_count: int, first: int = 0) -> float:
    """c: the least gamma at which m-of-n debounce raises over these judged values.

    ``values`` are the eq. 19 values of consecutive judged steps (-inf for
    STALLED).  c is the least, over the windows ending at positions j >=
    ``first``, of the ``raise_count``-th smallest value of
    values[max(0, j - window + 1) : j + 1]; +inf where no window holds
    ``raise_count`` values.  A step fails where value <= gamma, so a window
    holds ``raise_count`` failures iff gamma >= its m-th smallest value.

    Found by bisection over the sorted values, each probe a sliding count.
    """
    v = np.asarray(values, dtype=float)
    m = raise_count
    if v.size < m or first >= v.size:
        return math.inf
    lo = max(first - window + 1, 0)
    candidates = np.unique(v[lo:])  # the answer is one of the values a qualifying window holds
    tail = v[lo:]
    offset = first - lo

    def raises(gamma: float) -> bool:
        return bool((_window_counts(tail <= gamma, window)[offset:] >= m).any())

    if not raises(candidates[-1]):
        return math.inf
    high = candidates.size - 1  # raises(candidates[high]) holds, raises(candidates[low]) does not
    if raises(candidates[0]):
        return float(candidates[0])
    low = 0
    while high - low > 1:
        mid = (low + high) // 2
        if raises(candidates[mid]):
            high = mid
        else:
            low = mid
    return float(candidates[high])


def debounce(failed: np.ndarray, settings: DecisionSettings) -> tuple[np.ndarray, np.ndarray]:
    """(raise positions, clear positions) of the ``Debouncer`` over consecutive judged steps.

    Raise at the first position where at least raise_count of the last
    window judged steps failed, the fault inactive; clear at the first
    position, later than the raise, that ends clear_count passes in a row
    counted after the raise.  Exactly ``Debouncer.update`` without resets.
    """
    failed = np.asarray(failed, dtype=bool)
    n = failed.size
    counts = _window_counts(failed, settings.window)
    can_raise = counts >= settings.raise_count
    index = np.arange(n)
    last_failure = np.maximum.accumulate(np.where(failed, index, -1)) if n else index
    passes_in_a_row = index - last_failure
    raises, clears = [], []
    position = 0
    while position < n:
        hits = np.flatnonzero(can_raise[position:])
        if hits.size == 0:
            break
        raised = position + int(hits[0])
        raises.append(raised)
        after = raised + 1
        ok = (passes_in_a_row[after:] >= settings.clear_count) & (index[after:] - raised >= settings.clear_count)
        hits = np.flatnonzero(ok)
        if hits.size == 0:
            break
        cleared = after + int(hits[0])
        clears.append(cleared)
        position = cleared + 1
    return np.array(raises, dtype=np.int64), np.array(clears, dtype=np.int64)


def raise_times(criterion: Criterion, settings: DecisionSettings, time: np.ndarray, speed: np.ndarray,
                planned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(raise times, clear times) of the eq. 19 detector over one run's steps, as the daemon has them."""
    judged, values = judge(criterion, speed, planned)
    t = np.asarray(time)[judged]
    raised, cleared = debounce(values[judged] <= criterion.gamma, settings)
    return t[raised], t[cleared]


def effective_ratio(criterion: Criterion, value):
    """The ratio omega*(k+1)/omega^(k) at which the nominal model gives this eq. 19 value.

    det A~ = (1 - T R/L)(2 - T kfr/J - r) + T^2 kE kM/(L J) solved for r; -inf gives +inf.
    """
    m, t = criterion.motor, criterion.step
    det = np.cbrt(np.asarray(value, dtype=float) / criterion.det_c)
    coupling = t * t * m.kE * m.kM / (m.L * m.J)
    return 2.0 - t * m.kfr / m.J - (det - coupling) / (1.0 - t * m.R / m.L)


# ---------------------------------------------------------------------------
# Simulating batches (one worker task each)


@dataclass(frozen=True)
class RunSpec:
    """One run: its true motor, its fault (None: serviceable), its onset and its noise seed."""

    motor: MotorParameters
    case: int | None
    fault: Fault | None
    noise: np.random.SeedSequence


@dataclass(frozen=True)
class RunResult:
    """What one run showed.  ``c`` counts the windows ending at or after the onset (all for a
    serviceable run); ``c_before`` those ending before it.  Times in s from the run's start;
    ``raised``/``detection`` at the gamma the batch was judged at (nan where not judged or none)."""

    case: int | None
    onset: float
    c: float
    c_before: float
    c_time: float
    judged: int
    stalled: int
    raised_before_onset: bool = False
    detected: bool = False
    time_to_detect: float = math.nan


@dataclass(frozen=True)
class Batch:
    profile: DriveProfile
    trajectory: Trajectory
    steps: int
    runs: tuple[RunSpec, ...]
    gamma: float | None
    first: int  # index of the batch's first run, for progress


def simulate_batch(batch: Batch, report: Callable[[int], None] | None = None) -> list[RunResult]:
    profile = batch.profile
    n = len(batch.runs)
    motors = [r.motor for r in batch.runs]
    true_motor = MotorParameters(**{name: np.array([getattr(m, name) for m in motors])
                                    for name in MotorParameters.__dataclass_fields__})
    faults = [(r.fault,) if r.fault is not None else () for r in batch.runs]
    sim = DriveSimulator(profile, batch.trajectory, runs=n, true_motor=true_motor, faults=faults,
                         seed=[r.noise for r in batch.runs])
    speed = np.empty((n, batch.steps))
    planned = np.empty(batch.steps)
    done = 0
    while done < batch.steps:
        k = min(TIME_CHUNK, batch.steps - done)
        telemetry = sim.run(k)
        speed[:, done:done + k] = telemetry.speed
        planned[done:done + k] = telemetry.planned_speed
        done += k
        if report is not None:
            report(n * k)
    criterion = Criterion.from_profile(profile)
    judged, values = judge(criterion, speed, planned)
    del speed
    t_all = np.arange(batch.steps) * profile.step
    settings = profile.decision
    out = []
    for i, spec in enumerate(batch.runs):
        v = values[i][judged[i]]
        t = t_all[judged[i]]
        onset = spec.fault.start if spec.fault is not None else 0.0
        first = int(np.searchsorted(t, onset - 0.5 * profile.step))  # first judged step at or after the onset
        c = window_threshold(v, settings.window, settings.raise_count, first)
        c_before = window_threshold(v[:first], settings.window, settings.raise_count) if first else math.inf
        c_time = math.nan
        if math.isfinite(c) or c == -math.inf:
            counts = _window_counts(v <= c, settings.window)
            hit = np.flatnonzero(counts[first:] >= settings.raise_count)
            c_time = float(t[first + hit[0]]) if hit.size else math.nan
        result = RunResult(spec.case, onset, c, c_before, c_time, int(v.size), int(np.isneginf(v).sum()))
        if batch.gamma is not None:
            raised, cleared = debounce(v <= batch.gamma, settings)
            raised_t, cleared_t = t[raised], t[cleared]
            before = raised_t < onset
            if spec.fault is None:
                result = replace(result, raised_before_onset=bool(raised_t.size))
            else:
                after = raised_t[~before]
                # raises and clears alternate: more raises than clears before the onset leave it active
                active_at_onset = int(before.sum()) > int((cleared_t < onset).sum())
                detected = active_at_onset or bool(after.size)
                ttd = 0.0 if active_at_onset else (float(after[0] - onset) if after.size else math.nan)
                result = replace(result, raised_before_onset=bool(before.any()), detected=detected,
                                 time_to_detect=ttd)
        out.append(result)
    return out


def run_serially(batches: list[Batch], progress: Callable[[int], None] | None) -> list[RunResult]:
    """Every batch's results in batch order, in this process (the shell may hand in a process pool)."""
    results = []
    for batch in batches:
        results.extend(simulate_batch(batch, progress))
    return results


# ---------------------------------------------------------------------------
# Placing gamma


def round_down(value: float, digits: int = GAMMA_DIGITS) -> float:
    """``value`` rounded towards -inf to ``digits`` significant digits (a lower gamma alarms less).

    The caller checks that the result stays below the bound it must respect.
    """
    if value == 0.0 or not math.isfinite(value):
        return value
    value = float(f"{value:.12g}")  # drop the noise of the arithmetic before: 0.2 - 0.5 * 0.2 is 0.3
    exponent = math.floor(math.log10(abs(value))) - digits + 1
    scale = 10.0**exponent
    rounded = math.floor(value / scale) * scale
    rounded = float(f"{rounded:.{digits}g}")
    return rounded if rounded <= value else float(f"{rounded - scale:.{digits}g}")


def choose_gamma(healthy_c: Sequence[float], margin: float = DEFAULT_MARGIN,
                 false_alarm_rate: float | None = None) -> tuple[float, float]:
    """(gamma, bound): gamma between the serviceable c_run and the faults, and the bound it respects.

    Without a rate: bound = the least serviceable c_run (every gamma below it
    raises no alarm on these runs) and gamma = bound - margin * |bound|.
    With ``false_alarm_rate`` R: k = floor(R * runs) runs may raise; bound =
    the (k+1)-th smallest c_run and gamma the midpoint between it and the
    k-th smallest (the default placement when k = 0).  A run raises at gamma
    iff gamma >= its c_run.  gamma is then rounded down (``round_down``).
    """
    c = np.sort(np.asarray(healthy_c, dtype=float))
    if c.size == 0:
        raise CalibrationError("no serviceable run to place gamma against")
    if not margin >= 0.0:
        raise ValueError(f"margin must be >= 0; got {margin}")
    k = 0
    if false_alarm_rate is not None:
        if not 0.0 <= false_alarm_rate < 1.0:
            raise ValueError(f"false-alarm rate must be in [0, 1); got {false_alarm_rate}")
        k = min(int(math.floor(false_alarm_rate * c.size + 1e-9)), c.size - 1)
    bound = float(c[k])
    if bound == -math.inf:
        raise CalibrationError(
            f"{int(np.isneginf(c).sum())} of {c.size} serviceable runs raise at any gamma "
            "(at least raise_count stalled steps in a window): no gamma keeps them quiet")
    if bound == math.inf:
        raise CalibrationError("no serviceable run has raise_count judged steps in a window: nothing to bound gamma")
    if k == 0:
        gamma = bound - margin * abs(bound)
    else:
        below = float(c[k - 1])
        gamma = 0.5 * (below + bound) if math.isfinite(below) else bound - margin * abs(bound)
    gamma = round_down(gamma)
    if gamma >= bound:  # a rounding that reached the bound: one step further down
        gamma = round_down(math.nextafter(bound, -math.inf))
    return gamma, bound


# ---------------------------------------------------------------------------
# The calibration


@dataclass
class CaseRow:
    """The detection table's row of one fault case at the chosen gamma."""

    name: str
    kind: str
    severity: float | None
    runs: int
    detected: int
    median_time: float
    worst_time: float
    raised_before_onset: int
    c_median: float

    @property
    def rate(self) -> float:
        return self.detected / self.runs if self.runs else math.nan


@dataclass
class Calibration:
    profile: str
    source: str
    seed: int
    duration: float
    healthy_runs: int
    runs_per_case: int
    margin: float
    false_alarm_rate: float | None
    tolerances: Tolerances
    gamma: float
    bound: float
    previous_gamma: float
    false_alarms: int
    healthy_c: np.ndarray
    healthy_c_time: np.ndarray
    healthy_stalled: int
    healthy_judged: int
    rows: list[CaseRow]
    faulty_c: np.ndarray
    faulty_case: np.ndarray
    decision: DecisionSettings
    criterion: Criterion = field(repr=False)

    @property
    def gamma_ratio(self) -> float:
        """The ratio omega*/omega^ at which the nominal model reaches gamma."""
        return float(effective_ratio(self.criterion, self.gamma))

    @property
    def bound_ratio(self) -> float:
        return float(effective_ratio(self.criterion, self.bound))

    def how_chosen(self) -> str:
        if self.false_alarm_rate is None or self.bound == float(np.min(self.healthy_c)):
            rule = (f"the least c_run of {self.healthy_runs} serviceable runs ({self.bound:.4g}) "
                    f"less a {100 * self.margin:g} % margin")
        else:
            rule = (f"a false-alarm rate of {self.false_alarm_rate:g} over {self.healthy_runs} serviceable runs "
                    f"(bound {self.bound:.4g})")
        return f"{rule}; {self.duration:g} s runs, seed {self.seed}"

    def to_json(self) -> dict:
        per_case = [
            {"fault": r.name, "kind": r.kind, "severity": r.severity, "runs": r.runs, "detected": r.detected,
             "detection_rate": r.rate, "median_time_to_detect": _json(r.median_time),
             "worst_time_to_detect": _json(r.worst_time), "raised_before_onset": r.raised_before_onset,
             "median_c_run": _json(r.c_median)}
            for r in self.rows
        ]
        return {
            "profile": self.profile, "source": self.source, "seed": self.seed, "duration": self.duration,
            "healthy_runs": self.healthy_runs, "runs_per_fault_case": self.runs_per_case,
            "margin": self.margin, "false_alarm_rate_target": self.false_alarm_rate,
            "tolerances": self.tolerances.describe(),
            "decision": asdict(self.decision),
            "gamma": self.gamma, "gamma_ratio": _json(self.gamma_ratio), "bound": _json(self.bound),
            "bound_ratio": _json(self.bound_ratio), "previous_gamma": self.previous_gamma,
            "how_chosen": self.how_chosen(),
            "false_alarms": self.false_alarms,
            "healthy": {"c_run_min": _json(float(np.min(self.healthy_c))),
                        "c_run_median": _json(float(np.median(self.healthy_c))),
                        "stalled_steps": self.healthy_stalled, "judged_steps": self.healthy_judged,
                        "c_run": [_json(x) for x in self.healthy_c.tolist()]},
            "faults": per_case,
            "faulty_c_run": [[int(k), _json(x)] for k, x in zip(self.faulty_case.tolist(), self.faulty_c.tolist())],
        }


def _json(value):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return "-inf" if value < 0 else "inf"
    return value


def run_trajectory(profile: DriveProfile, duration: float) -> Trajectory:
    """The profile's trajectory preset, repeated to fill ``duration`` s."""
    cycle = preset(profile.trajectory, profile)
    return cycle.repeat(max(1, math.ceil(duration / cycle.duration)))


def batch_size(steps: int) -> int:
    """Runs per batch: CHUNK_RUNS, fewer for long runs; it depends on nothing but ``steps``."""
    return max(1, min(CHUNK_RUNS, CHUNK_STEPS // max(steps, 1)))


def _batches(profile, trajectory, steps, runs: list[RunSpec], gamma) -> list[Batch]:
    size = batch_size(steps)
    return [Batch(profile, trajectory, steps, tuple(runs[i:i + size]), gamma, i) for i in range(0, len(runs), size)]


def healthy_specs(profile: DriveProfile, runs: int, seed: int, tolerances: Tolerances) -> list[RunSpec]:
    specs = []
    for i in range(runs):
        params, noise = np.random.SeedSequence(seed, spawn_key=(0, i)).spawn(2)
        motor = tolerances.draw(profile.motor, np.random.default_rng(params))
        specs.append(RunSpec(motor, None, None, noise))
    return specs


def faulty_specs(profile: DriveProfile, cases: Sequence[FaultCase], runs_per_case: int, seed: int,
                 tolerances: Tolerances, duration: float) -> list[RunSpec]:
    specs = []
    for c, case in enumerate(cases):
        for j in range(runs_per_case):
            params, noise = np.random.SeedSequence(seed, spawn_key=(1, c, j)).spawn(2)
            rng = np.random.default_rng(params)
            motor = tolerances.draw(profile.motor, rng)
            onset = round(float(rng.uniform(*ONSET_WINDOW)) * duration, 3)  # whole ms
            specs.append(RunSpec(motor, c, case.fault(onset), noise))
    return specs


def split_runs(runs: int, cases: int) -> tuple[int, int]:
    """(serviceable runs, runs per fault case) of ``runs`` runs in all."""
    healthy = max(1, int(round(runs * HEALTHY_SHARE)))
    per_case = max(MIN_RUNS_PER_CASE, (runs - healthy) // max(cases, 1)) if cases else 0
    return healthy, per_case


def calibrate(
    profile: DriveProfile,
    *,
    runs: int = DEFAULT_RUNS,
    seed: int = 0,
    duration: float = DEFAULT_DURATION,
    margin: float = DEFAULT_MARGIN,
    false_alarm_rate: float | None = None,
    tolerances: Tolerances = Tolerances(),
    cases: Sequence[FaultCase] | None = None,
    healthy_runs: int | None = None,
    runs_per_case: int | None = None,
    run_batches: Callable[[list[Batch], Callable[[int], None] | None], list[RunResult]] = run_serially,
    progress: Callable[[int, int], None] | None = None,
) -> Calibration:
    """Simulate the serviceable and the faulty spaces of ``profile``, place gamma, tabulate detection.

    ``runs`` in all are split by ``split_runs`` unless ``healthy_runs`` or
    ``runs_per_case`` say otherwise.  ``progress(steps_done, steps_total)``
    is called as batches advance.  ``run_batches`` runs the simulation
    batches (default: one after the other, here); the result does not
    depend on how.
    """
    cases = list(default_fault_cases(profile) if cases is None else cases)
    n_healthy, per_case = split_runs(runs, len(cases))
    n_healthy = n_healthy if healthy_runs is None else healthy_runs
    per_case = per_case if runs_per_case is None else runs_per_case
    if n_healthy < 1:
        raise ValueError("calibration needs at least one serviceable run")
    if not duration > 0.0:
        raise ValueError(f"duration must be positive; got {duration}")
    steps = int(round(duration / profile.step))
    trajectory = run_trajectory(profile, duration)
    total = (n_healthy + per_case * len(cases)) * steps
    done = 0

    def advance(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total)

    healthy = run_batches(_batches(profile, trajectory, steps, healthy_specs(profile, n_healthy, seed, tolerances),
                                   None), advance)
    healthy_c = np.array([r.c for r in healthy])
    gamma, bound = choose_gamma(healthy_c, margin, false_alarm_rate)
    judged_profile = replace(profile, gamma=gamma)
    faulty = run_batches(_batches(judged_profile, trajectory, steps,
                                  faulty_specs(profile, cases, per_case, seed, tolerances, duration), gamma),
                         advance)
    rows = []
    for c, case in enumerate(cases):
        mine = [r for r in faulty if r.case == c]
        times = np.array([r.time_to_detect for r in mine if r.detected])
        cs = np.array([r.c for r in mine])
        rows.append(CaseRow(
            name=case.name, kind=case.kind, severity=case.severity, runs=len(mine),
            detected=int(sum(r.detected for r in mine)),
            median_time=float(np.median(times)) if times.size else math.nan,
            worst_time=float(times.max()) if times.size else math.nan,
            raised_before_onset=int(sum(r.raised_before_onset for r in mine)),
            c_median=float(np.median(cs)) if cs.size else math.nan,
        ))
    criterion = Criterion.from_profile(judged_profile)
    result = Calibration(
        profile=profile.name, source=profile.source, seed=seed, duration=duration, healthy_runs=n_healthy,
        runs_per_case=per_case, margin=margin, false_alarm_rate=false_alarm_rate, tolerances=tolerances,
        gamma=gamma, bound=bound, previous_gamma=profile.gamma,
        false_alarms=int(np.count_nonzero(healthy_c <= gamma)),
        healthy_c=healthy_c, healthy_c_time=np.array([r.c_time for r in healthy]),
        healthy_stalled=int(sum(r.stalled for r in healthy)), healthy_judged=int(sum(r.judged for r in healthy)),
        rows=rows, faulty_c=np.array([r.c for r in faulty]), faulty_case=np.array([r.case for r in faulty]),
        decision=profile.decision,
        criterion=criterion,
    )
    return result
