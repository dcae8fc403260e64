"""``python -m bench.detection``: issue 12's detection targets measured, the tables of docs/detection.md.

    python -m bench.detection [--quick] [--runs N] [--seed S] [--json F]
                              [--profiles NAME,...] [--faults TEXT,...] [--trajectories cnc,cruise]
                              [--serviceable-steps N] [--workers W]
    python -m bench.detection --from-json F [F ...]

For each example profile (drives/*.yaml) and two motors of other sizes
(``bench.identify.motors``: a 100 W servo and a 1 kW drive, their gamma placed
by ``core.calibration.calibrate`` on their cnc as ``calibrate --write`` places
it), on each trajectory (``cnc`` and ``cruise``), ``SECONDS`` s runs at the
profile's step T:

* **faulty runs**: a serviceable drive drawn within the profile's tolerance
  bands as ``calibrate`` draws it (``core.calibration_runs.faulty_specs``)
  with one fault of ``cases`` from an onset drawn within ``ONSET_WINDOW`` of
  the run, ``--runs`` runs (onsets, drives, noise) per fault, profile and
  trajectory;
* **serviceable runs** (``healthy_specs``), at least ``--serviceable-steps``
  steps per trajectory shared over the profiles: the false alarms, and on
  ``cnc`` the error of the parameter estimates at ``ESTIMATE_AT`` s.

Each run is judged by the daemon's own per-drive code: a ``DriveDiagnosis``
fed one ``Sample`` per step, the readings rounded to the resolution of the
DBC signals the profile's layout names (what the bus or a log carries), that
resolution told to the diagnosis as the pipeline tells it.  Install the
compiled build: it judges about three times faster.

Bookkeeping (TEAM.md's contract), on each run's list of ``FaultEvent``:
detected = any raise at or after the onset; the named cause = the kind of
the first raise of a cause kind (7-14, ``CAUSE_KINDS``) at or after the
onset; a false raise = a raise before the onset (or any raise of a
serviceable run); time to detect = from the onset to the first raise, in ms,
and in seconds of excited motion: the windows after the onset that the
drive's electrical estimate learnt from (``ElectricalEstimate.fresh``: the
daemon's own judgement that I and omega varied enough to tell R from kE)
times the window's span.  The same seed gives the same tables whatever the
number of workers.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from dcdiag_daemon.codec import FrameDecoder
from dcdiag_daemon.core.calibration import calibrate
from dcdiag_daemon.core.calibration_runs import RunSpec, faulty_specs, healthy_specs, run_trajectory
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import DriveDiagnosis, FaultEvent
from dcdiag_daemon.core.estimator import Resolution
from dcdiag_daemon.core.fault_cases import FaultCase
from dcdiag_daemon.core.parameters import drive_parameters
from dcdiag_daemon.core.profile import DriveProfile, MotorParameters
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.parallel import process_pool
from dcdiag_daemon.pipeline import RESOLVED

from .identify import motors, quantised

SECONDS = 20.0
ONSET_WINDOW = (0.4, 0.6)
"""A fault starts within these shares of the run (8-12 s of 20 s): after the estimates have settled
on the drive's level, with at least 8 s left to see it."""
TRAJECTORIES = ("cnc", "cruise")
ESTIMATE_AT = 10.0  # s of cnc after which a serviceable drive's estimates are compared with its truth
ESTIMATE_TARGETS = {"R": 0.05, "kE": 0.05, "kfr": 0.15, "J": 0.15}
DETECTION_TARGET, NAMING_TARGET = 0.95, 0.90
ABRUPT_TARGET_MS, EXCITED_TARGET_S = 20.0, 2.0
SERVICEABLE_STEPS = 10**7
"""Serviceable steps per trajectory for the false-alarm count (the issue's target: none in 10^7)."""
GAMMA_RUNS = 500  # serviceable runs of 10 s that place the gamma of a motor without a calibrated profile
EXAMPLES = ("x-axis", "y-axis", "z-axis")

CAUSE_KINDS = frozenset(range(FaultKind.RESISTANCE, 15))
"""Kinds 7-14 name what moved (TEAM.md): resistance, flux, friction, inertia, load, current, speed and
position sensor; 1-6 say only that something is wrong."""
CAUSE_LABELS = {7: "resistance", 8: "flux", 9: "friction", 10: "inertia", 11: "load", 12: "current_sensor",
                13: "speed_sensor", 14: "position_sensor"}
"""The labels of the cause kinds (``FaultKind.label``), those not yet in ``FaultKind`` included."""


@dataclass(frozen=True)
class Case:
    """One fault of the campaign: the catalogue's fault, the cause that names it, whether it is abrupt."""

    fault: FaultCase
    expected: str
    abrupt: bool = False
    must_name: bool = True  # False: detection alone meets the target; a cause named must still be ``expected``

    @property
    def name(self) -> str:
        return self.fault.name


def cases(profile: DriveProfile) -> list[Case]:
    """Issue 12's faults at its severities, scaled to ``profile`` as ``core.fault_cases`` scales its own.

    The overload is a jam of 0.4 of the stall torque kM*I_max: ``core.faults``'
    jam is a Coulomb torque that brakes a moving shaft and holds one at rest
    only while the motor's torque is within it, so below stall the drive
    overcomes it with current to spare.  The holding jam is 1.5 of stall.
    Offsets: the current sensor 5 % of I_max, the speed sensor 5 % of the
    nominal speed, the position sensor one revolution (2 pi rad: a lost count).
    """
    stall = profile.motor.kM * profile.limits.current
    i_max, w = profile.limits.current, profile.nominal_speed
    sensor = [
        Case(FaultCase("current-sensor:gain", 1.1), "current_sensor"),
        Case(FaultCase("current-sensor:offset", round(0.05 * i_max, 6), "current-sensor:offset +0.05 I_max"),
             "current_sensor"),
    ]
    for gain in (1.05, 0.95):
        sensor.append(Case(FaultCase("speed-sensor:gain", gain), "speed_sensor"))
    sensor.append(Case(FaultCase("speed-sensor:offset", round(0.05 * w, 6), "speed-sensor:offset +0.05 w_nom"),
                       "speed_sensor"))
    sensor += [Case(FaultCase("speed-sensor:stuck"), "speed_sensor", abrupt=True),
               Case(FaultCase("speed-sensor:dropout"), "speed_sensor", abrupt=True)]
    for gain in (1.05, 0.95):
        sensor.append(Case(FaultCase("position-sensor:gain", gain), "position_sensor"))
    sensor.append(Case(FaultCase("position-sensor:offset", round(2 * math.pi, 6),
                                 "position-sensor:offset 2 pi rad"), "position_sensor"))
    sensor += [Case(FaultCase("position-sensor:stuck"), "position_sensor", abrupt=True),
               Case(FaultCase("position-sensor:dropout"), "position_sensor", abrupt=True)]
    return [
        Case(FaultCase("resistance", 1.2), "resistance"),
        Case(FaultCase("demagnetisation", 0.9), "flux"),
        Case(FaultCase("friction", 2.0), "friction"),
        Case(FaultCase("inertia", 1.5), "inertia"),
        Case(FaultCase("jam", round(0.4 * stall, 6), "overload: jam 0.4 kM*I_max"), "load"),
        Case(FaultCase("lost-load", 0.5), "load"),
        *sensor,
        Case(FaultCase("jam", round(1.5 * stall, 6), "jam 1.5 kM*I_max"), "load", abrupt=True, must_name=False),
    ]


# --- bookkeeping on one run's events (pure; tests/test_bench_detection.py works it by hand) ---


def _at_or_after(event: FaultEvent, onset: float, step: float) -> bool:
    return event.time >= onset - 0.5 * step  # the step at the onset is the first faulty one


def first_raise(events: Iterable[FaultEvent], onset: float, step: float,
                kinds: frozenset[int] | None = None) -> FaultEvent | None:
    """The first raise at or after ``onset`` (of one of ``kinds``, where given); None where none."""
    for e in events:
        if e.transition is Transition.RAISE and _at_or_after(e, onset, step) and (kinds is None or e.kind in kinds):
            return e
    return None


def named_cause(events: Iterable[FaultEvent], onset: float, step: float) -> str | None:
    """The label of the first cause-kind raise at or after ``onset``: what the daemon names as moved."""
    e = first_raise(events, onset, step, CAUSE_KINDS)
    return None if e is None else CAUSE_LABELS[int(e.kind)]


def false_raises(events: Iterable[FaultEvent], onset: float, step: float) -> list[FaultEvent]:
    """The raises before ``onset``: of a drive that was serviceable then (math.inf: a serviceable run)."""
    return [e for e in events if e.transition is Transition.RAISE and not _at_or_after(e, onset, step)]


def while_faulty(events: Iterable[tuple[float, str, str, str]], onset: float, step: float) -> tuple[int, int]:
    """(raises, clears) at or after ``onset`` of an Outcome's events: the fault is held to the run's end, so
    every clear after the onset is a clear while faulty (issue 12 item 5: a fault that persists stays raised)."""
    raises = clears = 0
    for time_, _kind, transition, _cause in events:
        if time_ >= onset - 0.5 * step:
            if transition == Transition.RAISE.value:
                raises += 1
            elif transition == Transition.CLEAR.value:
                clears += 1
    return raises, clears


def excited_seconds(excited: Sequence[float], onset: float, until: float, span: float, step: float) -> float:
    """Seconds of excited motion from ``onset`` to ``until``: ``span`` per excited window ending in between.

    ``excited`` holds the end times of the windows the electrical estimate learnt from.
    """
    return span * sum(1 for t in excited if onset - 0.5 * step <= t <= until + 0.5 * step)


# --- simulating and judging ---


@dataclass(frozen=True)
class Task:
    """Runs of one profile on one trajectory, simulated as one batch and judged one by one."""

    profile: DriveProfile
    trajectory: str
    specs: tuple[RunSpec, ...]
    labels: tuple[str, ...]  # the case's name, "serviceable" for a serviceable run
    runs: tuple[int, ...]  # the run's index j within its case (its seed's spawn key)
    steps: int


@dataclass
class Outcome:
    """What one run showed.  ``onset`` inf for a serviceable run; times in s from the run's start."""

    profile: str
    trajectory: str
    label: str
    run: int
    onset: float
    events: list[tuple[float, str, str, str]]  # (time, kind label, raise/clear, cause)
    detected: bool = False
    detect_ms: float = math.nan
    detect_excited_s: float = math.nan
    named: str | None = None
    false_raises: list[tuple[float, str]] = field(default_factory=list)
    steps: int = 0
    estimate_errors: dict[str, float] = field(default_factory=dict)
    step: float = 1e-3  # the profile's step (s); every profile of the campaign has 1 ms


def resolution_of(profile: DriveProfile) -> dict[str, float]:
    """Role -> the step of its DBC signal (0 for a float), as the pipeline finds it."""
    return FrameDecoder([profile]).resolutions[0]


def _estimates(diagnosis: DriveDiagnosis) -> dict[str, float]:
    """The daemon's fast estimates (``drive_parameters``): R, kE, J, kfr and the load."""
    e = diagnosis.electrical
    return {} if e is None else drive_parameters(e, diagnosis.mechanical)


def judge_task(task: Task) -> list[Outcome]:
    """Simulate the task's runs as one batch, feed each run's steps to a diagnosis of its own, keep its events."""
    profile, n = task.profile, len(task.specs)
    step = profile.step
    resolution = resolution_of(profile)
    true_motor = MotorParameters(**{k: np.array([getattr(s.motor, k) for s in task.specs])
                                    for k in MotorParameters.__dataclass_fields__})
    trajectory = run_trajectory(replace(profile, trajectory=task.trajectory), SECONDS)
    sim = DriveSimulator(profile, trajectory, runs=n, true_motor=true_motor,
                         faults=[(s.fault,) if s.fault is not None else () for s in task.specs],
                         seed=[s.noise for s in task.specs])
    q = Resolution(*(resolution.get(role, 0.0) for role in RESOLVED))
    diagnoses = [DriveDiagnosis(profile, 0.0, resolution=q) for _ in range(n)]
    onsets = [s.fault.start if s.fault is not None else math.inf for s in task.specs]
    events: list[list[FaultEvent]] = [[] for _ in range(n)]
    excited: list[list[float]] = [[] for _ in range(n)]
    estimated: list[dict[str, float]] = [{} for _ in range(n)]
    span = diagnoses[0].electrical.window.span if diagnoses[0].electrical is not None else math.nan
    done = 0
    while done < task.steps:
        k = min(1000, task.steps - done)
        tel = sim.run(k)
        channels = {"current": tel.current, "speed": tel.speed, "position": tel.position, "voltage": tel.voltage}
        rounded = {role: quantised(values, resolution[role]) if resolution.get(role) else values
                   for role, values in channels.items()}
        planned = tel.planned_speed
        if resolution.get("planned_speed"):
            planned = quantised(planned, resolution["planned_speed"])
        times, planned_list = tel.time.tolist(), planned.tolist()
        for r in range(n):
            diagnosis, found, fresh = diagnoses[r], events[r], excited[r]
            cur, spd, pos, volt = (rounded[c][r].tolist() for c in ("current", "speed", "position", "voltage"))
            onset, electrical = onsets[r], diagnosis.electrical
            for i in range(k):
                t = times[i]
                found += diagnosis.observe(Sample(t, cur[i], spd[i], pos[i], planned_list[i], volt[i]))
                if electrical is not None and electrical.fresh and t >= onset - 0.5 * step:
                    fresh.append(t)
            if task.trajectory == "cnc" and not estimated[r] and times[-1] + step >= ESTIMATE_AT - 0.5 * step:
                truth = task.specs[r].motor
                estimated[r] = {name: value / getattr(truth, name) - 1.0
                                for name, value in _estimates(diagnosis).items() if name in ESTIMATE_TARGETS}
        done += k
    out = []
    for r, spec in enumerate(task.specs):
        onset = onsets[r]
        first = first_raise(events[r], onset, step)
        outcome = Outcome(profile.name, task.trajectory, task.labels[r], task.runs[r], onset,
                          [(e.time, e.kind.label, e.transition.value, e.cause) for e in events[r]],
                          false_raises=[(e.time, e.kind.label) for e in false_raises(events[r], onset, step)],
                          steps=task.steps if spec.fault is None else int(round(onset / step)),
                          estimate_errors=estimated[r] if spec.fault is None else {}, step=step)
        if first is not None:
            outcome.detected = True
            outcome.detect_ms = 1e3 * (first.time - onset)
            outcome.detect_excited_s = excited_seconds(excited[r], onset, first.time, span, step)
            outcome.named = named_cause(events[r], onset, step)
        out.append(outcome)
    return out


def with_gamma(profile: DriveProfile, runs: int, seed: int, workers: int) -> DriveProfile:
    """``profile`` with the gamma ``calibrate`` places from ``runs`` serviceable runs (no fault cases)."""
    return replace(profile, gamma=calibrate(profile, runs=runs, seed=seed, cases=[],
                                            run_batches=process_pool(workers)).gamma)


def profiles_under_test(quick: bool, seed: int, workers: int, names: Sequence[str] | None) -> list[DriveProfile]:
    """The example profiles as shipped and the other motors with a gamma of their own."""
    chosen = [p for p in motors() if (names is None or p.name in names) and (not quick or p.name == "x-axis")]
    return [p if p.name in EXAMPLES else with_gamma(p, GAMMA_RUNS, seed, workers) for p in chosen]


def make_tasks(profiles: Sequence[DriveProfile], trajectories: Sequence[str], runs: int, seed: int,
               serviceable_steps: int, only: Sequence[str] | None) -> tuple[list[Task], list[Task]]:
    """(faulty tasks, serviceable tasks); each run's drive and noise come from its seed's spawn key."""
    steps = int(round(SECONDS / profiles[0].step))
    faulty, serviceable = [], []
    per_profile = max(1, math.ceil(serviceable_steps / steps / len(profiles)))
    for profile in profiles:
        mine = [c for c in cases(profile) if only is None or any(o in c.name for o in only)]
        specs = faulty_specs(profile, [c.fault for c in mine], [runs] * len(mine), seed, profile.tolerances,
                             SECONDS, ONSET_WINDOW) if mine else []
        labels = tuple(mine[s.case].name for s in specs)
        indices = tuple(j for _ in mine for j in range(runs))
        healthy = healthy_specs(profile, per_profile, seed, profile.tolerances)
        for trajectory in trajectories:
            if specs:
                faulty.append(Task(profile, trajectory, tuple(specs), labels, indices, steps))
            for first in range(0, per_profile, 100):  # a batch of at most 100 runs: about 2e6 steps a task
                chunk = healthy[first:first + 100]
                serviceable.append(Task(profile, trajectory, tuple(chunk), ("serviceable",) * len(chunk),
                                        tuple(range(first, first + len(chunk))), steps))
    return faulty, serviceable


def run_tasks(tasks: Sequence[Task], workers: int) -> list[Outcome]:
    """Every task's outcomes in task order; on ``workers`` processes (forked) where more than one.

    Each task done (in order) is a line on stderr.
    """
    started = time.perf_counter()
    out: list[Outcome] = []

    def done(i: int, outcomes: list[Outcome]) -> None:
        out.extend(outcomes)
        t = tasks[i]
        print(f"task {i + 1} of {len(tasks)} done: {t.profile.name} {t.trajectory}, {len(t.specs)} runs "
              f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)

    if workers <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            done(i, judge_task(task))
        return out
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
        for i, outcomes in enumerate(pool.map(judge_task, tasks)):
            done(i, outcomes)
    return out


# --- tables ---


def _ms(values: Sequence[float]) -> str:
    if not values:
        return "-"
    return f"{np.median(values):.0f} / {max(values):.0f}"


def _s(values: Sequence[float]) -> str:
    if not values:
        return "-"
    return f"{np.median(values):.2f} / {max(values):.2f}"


def detection_table(outcomes: Sequence[Outcome], case_list: Sequence[Case], trajectories: Sequence[str]) -> list[str]:
    lines = ["| fault | trajectory | detected | named right (of detected) | time to detect, median / worst (ms) "
             "| excited s to detect, median / worst | false raises before onset | raises / clears while faulty |",
             "|---|---|---|---|---|---|---|---|"]
    for case in case_list:
        for trajectory in trajectories:
            mine = [o for o in outcomes if o.label == case.name and o.trajectory == trajectory]
            if not mine:
                continue
            hit = [o for o in mine if o.detected]
            judged = hit if case.must_name else [o for o in hit if o.named is not None]
            right = sum(o.named == case.expected for o in judged)
            target_ok = len(hit) >= DETECTION_TARGET * len(mine)
            named = f"{right} of {len(judged)}" + (f" ({100 * right / len(judged):.0f} %)" if judged else "")
            if not case.must_name:
                named += " of those named"
            lines.append(f"| {case.name} | {trajectory} | {'' if target_ok else '**'}{len(hit)} of {len(mine)}"
                         f"{'' if target_ok else '**'} | {named} | {_ms([o.detect_ms for o in hit])} "
                         f"| {_s([o.detect_excited_s for o in hit])} | {sum(len(o.false_raises) for o in mine)} "
                         f"| {_while_faulty(mine)} |")
    return lines


def _while_faulty(outcomes: Sequence[Outcome]) -> str:
    counts = [while_faulty(o.events, o.onset, o.step) for o in outcomes]
    return f"{sum(r for r, _ in counts)} / {sum(c for _, c in counts)}"


def profile_table(outcomes: Sequence[Outcome], case_list: Sequence[Case], trajectories: Sequence[str]) -> list[str]:
    """Runs detected per fault and profile, one cell per profile: cnc · cruise (in ``trajectories``' order)."""
    profiles = list(dict.fromkeys(o.profile for o in outcomes))
    lines = ["| fault | " + " | ".join(profiles) + " |", "|---" * (len(profiles) + 1) + "|"]
    for case in case_list:
        cells = []
        for profile in profiles:
            parts = []
            for trajectory in trajectories:
                mine = [o for o in outcomes if o.label == case.name and o.profile == profile
                        and o.trajectory == trajectory]
                parts.append(f"{sum(o.detected for o in mine)}/{len(mine)}" if mine else "-")
            cells.append(" · ".join(parts))
        lines.append(f"| {case.name} | " + " | ".join(cells) + " |")
    return lines


def target_lines(faulty: Sequence[Outcome], serviceable: Sequence[Outcome], case_list: Sequence[Case],
                 trajectories: Sequence[str]) -> list[str]:
    """Issue 12's targets, each met or not, with the fault x trajectory cells that miss it."""
    detection, naming, timing = [], [], []
    cells = 0
    for case in case_list:
        for trajectory in trajectories:
            mine = [o for o in faulty if o.label == case.name and o.trajectory == trajectory]
            if not mine:
                continue
            cells += 1
            hit = [o for o in mine if o.detected]
            where = f"{case.name} on {trajectory}"
            if len(hit) < DETECTION_TARGET * len(mine):
                detection.append(f"{where} {100 * len(hit) / len(mine):.0f} %")
            judged = hit if case.must_name else [o for o in hit if o.named is not None]
            right = sum(o.named == case.expected for o in judged)
            if judged and right < NAMING_TARGET * len(judged) or case.must_name and not judged:
                naming.append(f"{where} {100 * right / len(judged):.0f} %" if judged else f"{where} none detected")
            if case.abrupt:
                worst = max((o.detect_ms for o in hit), default=math.inf)
                if worst > ABRUPT_TARGET_MS:
                    timing.append(f"{where} worst {worst:.0f} ms")
            else:
                worst = max((o.detect_excited_s for o in hit), default=math.inf)
                if worst > EXCITED_TARGET_S:
                    timing.append(f"{where} worst {worst:.2f} excited s")

    def verdict(name: str, missing: list[str]) -> str:
        if not missing:
            return f"- {name}: **met** in all {cells} fault x trajectory cells"
        return f"- {name}: **missed** in {len(missing)} of {cells} cells: " + "; ".join(missing)

    clears = [(o, while_faulty(o.events, o.onset, o.step)[1]) for o in faulty]
    flapping = [o for o, c in clears if c]
    lines = [verdict(f"detected in >= {DETECTION_TARGET:.0%} of runs", detection),
             verdict(f"the right cause named in >= {NAMING_TARGET:.0%} of detected runs", naming),
             verdict(f"time to detect: abrupt <= {ABRUPT_TARGET_MS:g} ms, others <= {EXCITED_TARGET_S:g} s of "
                     "excited motion (worst run)", timing),
             f"- a fault that persists stays raised (no clear while faulty): "
             f"{'**met**' if not flapping else '**not met**'} ({sum(c for _, c in clears)} clears in "
             f"{len(flapping)} of {len(faulty)} faulty runs)"]
    for trajectory in trajectories:
        mine = [o for o in serviceable if o.trajectory == trajectory]
        steps, raised = sum(o.steps for o in mine), sum(bool(o.false_raises) for o in mine)
        ok = raised == 0 and steps >= SERVICEABLE_STEPS
        lines.append(f"- no false alarm in >= {SERVICEABLE_STEPS:.0e} serviceable steps on {trajectory}: "
                     f"{'**met**' if ok else '**not met**'} ({raised} of {len(mine)} runs raised, {steps:.3g} steps)")
    estimated = [o for o in serviceable if o.estimate_errors]
    for name, bound in ESTIMATE_TARGETS.items():
        errors = [abs(o.estimate_errors[name]) for o in estimated if name in o.estimate_errors]
        if not errors:
            lines.append(f"- {name} within ±{bound:.0%} after {ESTIMATE_AT:g} s of cnc: **not estimated**")
            continue
        share = float(np.mean(np.array(errors) <= bound))
        lines.append(f"- {name} within ±{bound:.0%} after {ESTIMATE_AT:g} s of cnc: "
                     f"{'**met**' if share == 1.0 else '**not met**'}: {100 * share:.1f} % of {len(errors)} runs within it "
                     f"(worst {100 * max(errors):.2f} %)")
    return lines


def confusion_table(outcomes: Sequence[Outcome], case_list: Sequence[Case]) -> list[str]:
    """True fault x named cause over the detected runs of every trajectory; 'none': detected, no cause named."""
    columns = list(CAUSE_LABELS.values()) + ["none", "missed"]
    lines = ["| fault (expected) | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for case in case_list:
        mine = [o for o in outcomes if o.label == case.name]
        if not mine:
            continue
        counts = Counter("missed" if not o.detected else (o.named or "none") for o in mine)
        cells = [(f"**{counts[c]}**" if c == case.expected and counts[c] else str(counts[c] or "")) for c in columns]
        lines.append(f"| {case.name} ({case.expected}) | " + " | ".join(cells) + " |")
    return lines


def misses(outcomes: Sequence[Outcome], seed: int) -> list[str]:
    """The faulty runs that raised nothing after their onset, per profile, trajectory and fault: their runs j
    (with the seed, what reproduces them) and onsets, and what had raised before the onset."""
    groups: dict[tuple[str, str, str], list[Outcome]] = {}
    for o in outcomes:
        if o.label != "serviceable" and not o.detected:
            groups.setdefault((o.profile, o.trajectory, o.label), []).append(o)
    lines = []
    for (profile, trajectory, label), runs in groups.items():
        before = sorted({k for o in runs for _, k in o.false_raises})
        lines.append(f"- {profile} {trajectory} {label}: run{'s' if len(runs) > 1 else ''} "
                     f"{', '.join(str(o.run) for o in runs)} (seed {seed}; onsets "
                     f"{', '.join(f'{o.onset:.3f}' for o in runs)} s)"
                     + (f"; already raised before the onset: {', '.join(before)}" if before else ""))
    return lines


def false_alarm_lines(outcomes: Sequence[Outcome], trajectories: Sequence[str], seed: int) -> list[str]:
    """The serviceable runs' raises per trajectory, then per profile that raised: when, and three examples."""
    lines = ["| trajectory | serviceable runs | steps | runs that raised | raises by kind |", "|---|---|---|---|---|"]
    details = []
    for trajectory in trajectories:
        mine = [o for o in outcomes if o.label == "serviceable" and o.trajectory == trajectory]
        kinds = Counter(k for o in mine for _, k in o.false_raises)
        lines.append(f"| {trajectory} | {len(mine)} | {sum(o.steps for o in mine):.3g} | "
                     f"{sum(bool(o.false_raises) for o in mine)} | "
                     + (", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) or "none") + " |")
        for profile in dict.fromkeys(o.profile for o in mine):
            raised = [o for o in mine if o.profile == profile and o.false_raises]
            if not raised:
                continue
            times = [t for o in raised for t, _ in o.false_raises]
            examples = "; ".join(f"run {o.run}: " + ", ".join(f"{k} at {t:.3f} s" + (f" ({c})" if c else "")
                                                               for t, k, tr, c in o.events if tr == "raise")
                                 for o in raised[:3])
            details.append(f"- {profile} on {trajectory} (seed {seed}): {len(raised)} of "
                           f"{sum(o.profile == profile for o in mine)} runs raised, at {min(times):.3f}-"
                           f"{max(times):.3f} s; {examples}")
    return lines + ([""] + details if details else [])


def estimate_lines(outcomes: Sequence[Outcome]) -> list[str]:
    mine = [o for o in outcomes if o.label == "serviceable" and o.estimate_errors]
    names = sorted({n for o in mine for n in o.estimate_errors}, key=list(ESTIMATE_TARGETS).index)
    lines = ["| profile | runs | " + " | ".join(f"{n}: median / worst error, within ±{ESTIMATE_TARGETS[n]:.0%}"
                                                for n in names) + " |", "|---" * (len(names) + 2) + "|"]
    for profile in dict.fromkeys(o.profile for o in mine):
        rows = [o for o in mine if o.profile == profile]
        cells = []
        for n in names:
            err = np.abs([o.estimate_errors[n] for o in rows if n in o.estimate_errors])
            cells.append(f"{100 * np.median(err):.2f} % / {100 * err.max():.2f} %, "
                         f"{100 * np.mean(err <= ESTIMATE_TARGETS[n]):.0f} %")
        lines.append(f"| {profile} | {len(rows)} | " + " | ".join(cells) + " |")
    missing = [n for n in ESTIMATE_TARGETS if n not in names]
    if missing:
        lines.append(f"\nnot estimated on the daemon's path: {', '.join(missing)}")
    return lines


def report(faulty: Sequence[Outcome], serviceable: Sequence[Outcome], case_list: Sequence[Case],
           trajectories: Sequence[str], seed: int) -> list[str]:
    detected = sum(o.detected for o in faulty)
    named = sum(o.detected and o.named == c.expected for o in faulty for c in case_list if c.name == o.label)
    lines = ["#### Targets", "", *target_lines(faulty, serviceable, case_list, trajectories), "",
             f"#### Detection ({len(faulty)} faulty runs: {detected} detected, {named} named right)", "",
             *detection_table(faulty, case_list, trajectories), "",
             "#### Runs detected per profile (cnc · cruise)", "", *profile_table(faulty, case_list, trajectories), "",
             "#### Confusion: true fault x named cause (all trajectories)", "",
             *confusion_table(faulty, case_list), "",
             "#### Serviceable drives: false alarms", "", *false_alarm_lines(serviceable, trajectories, seed), "",
             f"#### Parameter estimates of serviceable drives after {ESTIMATE_AT:g} s of cnc", "",
             *estimate_lines(serviceable)]
    missed = misses(faulty, seed)
    if missed:
        lines += ["", "#### Runs missed", "", *missed]
    return lines


def print_report(outcomes: Sequence[Outcome], gammas: dict[str, float], runs: int, seed: int) -> None:
    """The header (drives, the gamma of those without a calibrated profile) and the tables, on stdout."""
    faulty = [o for o in outcomes if o.label != "serviceable"]
    serviceable = [o for o in outcomes if o.label == "serviceable"]
    case_list = list({c.name: c for p in motors() for c in cases(p)}.values())
    trajectories = [t for t in TRAJECTORIES if any(o.trajectory == t for o in outcomes)]
    print(f"# bench.detection: {', '.join(gammas)}; {', '.join(trajectories)}; {runs} run(s) per fault; seed {seed}; "
          + ", ".join(f"{name} gamma {gamma:g}" for name, gamma in gammas.items() if name not in EXAMPLES))
    print("\n".join(report(faulty, serviceable, case_list, trajectories, seed)))


def from_json(paths: Sequence[str]) -> int:
    """The tables of earlier ``--json`` files of one seed, merged: e.g. a faulty and a serviceable part."""
    loaded = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            loaded.append(json.load(f))
    seeds = {d["seed"] for d in loaded}
    if len(seeds) != 1:
        print(f"error: {', '.join(paths)} hold seeds {sorted(seeds)}; merge the runs of one seed", file=sys.stderr)
        return 2
    gammas = {name: v["gamma"] for d in loaded for name, v in d["profiles"].items()}
    outcomes = [Outcome(**o) for d in loaded for o in d["outcomes"]]
    print_report(outcomes, gammas, max(d["runs"] for d in loaded), seeds.pop())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.detection", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="x-axis only, 1 run per fault, 10 serviceable runs per "
                        "trajectory: about a minute compiled")
    parser.add_argument("--runs", type=int, default=3, help="runs per fault, profile and trajectory (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="F", help="write every run's outcome as JSON")
    parser.add_argument("--from-json", nargs="+", metavar="F", help="simulate nothing: print the tables of these "
                        "--json files of one seed, merged (a faulty-only and a serviceable-only part, say)")
    parser.add_argument("--profiles", help="comma-separated profile names (default: all five)")
    parser.add_argument("--faults", help="comma-separated texts: only the faults whose name holds one (none: a "
                        "text no fault holds, e.g. -)")
    parser.add_argument("--trajectories", default=",".join(TRAJECTORIES))
    parser.add_argument("--serviceable-steps", type=float, default=SERVICEABLE_STEPS,
                        help=f"serviceable steps per trajectory (default {SERVICEABLE_STEPS:.0e}); 0: none")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.from_json:
        return from_json(args.from_json)
    runs = 1 if args.quick else args.runs
    serviceable_steps = min(args.serviceable_steps, 10 * SECONDS / 1e-3) if args.quick else args.serviceable_steps
    started = time.perf_counter()
    profiles = profiles_under_test(args.quick, args.seed, args.workers,
                                   args.profiles.split(",") if args.profiles else None)
    only = args.faults.split(",") if args.faults else None
    faulty_tasks, serviceable_tasks = make_tasks(profiles, args.trajectories.split(","), runs, args.seed,
                                                 int(serviceable_steps) if serviceable_steps else 0, only)
    if not serviceable_steps:
        serviceable_tasks = []
    outcomes = run_tasks(faulty_tasks + serviceable_tasks, args.workers)
    gammas = {p.name: p.gamma for p in profiles}
    print_report(outcomes, gammas, runs, args.seed)
    print(f"\n{sum(o.steps if o.label == 'serviceable' else int(SECONDS / 1e-3) for o in outcomes):.3g} steps in "
          f"{time.perf_counter() - started:.0f} s", file=sys.stderr)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"seed": args.seed, "runs": runs, "seconds": SECONDS, "onset_window": ONSET_WINDOW,
                       "profiles": {name: {"gamma": gamma} for name, gamma in gammas.items()},
                       "outcomes": [asdict(o) for o in outcomes]}, f, indent=0, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
