"""Simulating calibration runs in batches: the serviceable and faulty drives, judged on arrays.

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
from dataclasses import dataclass, replace

import numpy as np

from .criterion import Criterion
from .detectors.identifiability import eq19_conditions
from .fault_cases import FaultCase
from .faults import Fault
from .judging import debounce, judge, judgement_conditions, plan_conditions, window_counts, window_threshold
from .profile import DriveProfile, MotorParameters, Tolerances
from .simulator import DriveSimulator
from .trajectory import Trajectory, preset

CHUNK_RUNS = 250
"""Runs simulated in one batch (one worker task): wide enough for numpy, small enough for memory."""
CHUNK_STEPS = 2_500_000
"""At most this many run-steps in one batch (250 runs of 10 s at 1 ms): longer runs, narrower batches."""
TIME_CHUNK = 1000
"""Telemetry steps asked of the simulator at once; only the speed is kept."""
ONSET_WINDOW = (0.1, 0.5)
"""A fault starts at a time drawn uniformly within these shares of the run's duration."""


def draw_motor(tolerances: Tolerances, motor: MotorParameters, rng: np.random.Generator) -> MotorParameters:
    """One serviceable drive within ``tolerances`` of ``motor``: the six draws in a fixed order from ``rng``."""
    t = tolerances
    r = rng.uniform(*t.R) * (1.0 + t.copper_tempco * rng.uniform(0.0, t.warm_up))
    l_factor = rng.uniform(*t.L)
    k = rng.uniform(*t.k)
    j = rng.uniform(*t.J)
    kfr = math.exp(rng.uniform(math.log(t.kfr[0]), math.log(t.kfr[1])))
    return MotorParameters(R=motor.R * r, L=motor.L * l_factor, kE=motor.kE * k, kM=motor.kM * k,
                           J=motor.J * j, kfr=motor.kfr * kfr)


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
    conditions = plan_conditions(eq19_conditions(profile), planned)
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
            counts = window_counts(v <= c, settings.window)
            hit = np.flatnonzero(counts[first:] >= settings.raise_count)
            c_time = float(t[first + hit[0]]) if hit.size else math.nan
        result = RunResult(spec.case, onset, c, c_before, c_time, int(v.size), int(np.isneginf(v).sum()))
        if batch.gamma is not None:
            raised, cleared = debounce(v <= batch.gamma, settings, judgement_conditions(conditions[judged[i]], v))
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



def run_trajectory(profile: DriveProfile, duration: float) -> Trajectory:
    """The profile's trajectory preset, repeated to fill ``duration`` s."""
    cycle = preset(profile.trajectory, profile)
    return cycle.repeat(max(1, math.ceil(duration / cycle.duration)))


def batch_size(steps: int) -> int:
    """Runs per batch: CHUNK_RUNS, fewer for long runs; it depends on nothing but ``steps``."""
    return max(1, min(CHUNK_RUNS, CHUNK_STEPS // max(steps, 1)))


def make_batches(profile, trajectory, steps, runs: list[RunSpec], gamma) -> list[Batch]:
    size = batch_size(steps)
    return [Batch(profile, trajectory, steps, tuple(runs[i:i + size]), gamma, i) for i in range(0, len(runs), size)]


def healthy_specs(profile: DriveProfile, runs: int, seed: int, tolerances: Tolerances) -> list[RunSpec]:
    specs = []
    for i in range(runs):
        params, noise = np.random.SeedSequence(seed, spawn_key=(0, i)).spawn(2)
        motor = draw_motor(tolerances, profile.motor, np.random.default_rng(params))
        specs.append(RunSpec(motor, None, None, noise))
    return specs


def faulty_specs(profile: DriveProfile, cases: Sequence[FaultCase], runs_per_case: Sequence[int], seed: int,
                 tolerances: Tolerances, duration: float,
                 onset_window: tuple[float, float] = ONSET_WINDOW) -> list[RunSpec]:
    """Runs j of each case c; each fault starts at a whole ms drawn within ``onset_window`` of ``duration``."""
    specs = []
    for c, (case, runs) in enumerate(zip(cases, runs_per_case, strict=True)):
        for j in range(runs):
            params, noise = np.random.SeedSequence(seed, spawn_key=(1, c, j)).spawn(2)
            rng = np.random.default_rng(params)
            motor = draw_motor(tolerances, profile.motor, rng)
            onset = round(float(rng.uniform(*onset_window)) * duration, 3)  # whole ms
            specs.append(RunSpec(motor, c, case.fault(onset), noise))
    return specs

