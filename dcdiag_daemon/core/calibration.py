"""Choosing gamma by simulation, as the paper prescribes, and the detection table.

The paper (eq. 19) picks gamma "by modelling the state matrix for cases when
the parameters of matrix A exit from the space of realizable values of a
working object".  ``calibrate`` does that for one profile:

* the **serviceable space**: runs of a drive whose true parameters are drawn
  within the profile's tolerance bands (``core.profile.Tolerances``) around
  its motor, playing the profile's trajectory preset over and over, with the
  sensor noise of eq. 8 (the simulator's);
* the **faulty space**: the same, with one fault of the catalogue at a
  graded severity outside the bands (``core.fault_cases``), starting at
  a random time of the run;
* every run is judged as the live daemon judges it (``core.judging``: the
  verdicts and eq. 19 values of ``evaluate_array`` with the
  previous step's plan, then the ``Debouncer``'s m-of-n raise and its
  clear on evidence in the plan's conditions (``plan_conditions``) over the
  judged steps, ``debounce``);
* gamma is put between the two: by default the largest gamma at which no
  serviceable run raises, less a margin; or the gamma that meets a target
  false-alarm rate over the serviceable runs (``core.gamma_placement``).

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
How the runs are drawn and simulated, reproducibly: ``core.calibration_runs``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .calibration_runs import Batch, RunResult, faulty_specs, healthy_specs, make_batches, run_serially, run_trajectory
from .criterion import Criterion
from .fault_cases import FaultCase, default_fault_cases
from .gamma_placement import DEFAULT_MARGIN, choose_gamma, effective_ratio
from .profile import DecisionSettings, DriveProfile, Tolerances

DEFAULT_RUNS = 1000
"""Runs in all: the larger half serviceable, the rest shared over the fault cases (``split_runs``)."""
DEFAULT_DURATION = 10.0
"""Seconds of each run."""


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

    @property
    def faulty_runs(self) -> int:
        return sum(r.runs for r in self.rows)

    @property
    def runs(self) -> int:
        """Runs in all, serviceable and faulty."""
        return self.healthy_runs + self.faulty_runs


def min_runs(cases: int) -> int:
    """The fewest runs in all that ``split_runs`` can share out: one per fault case, and as many serviceable."""
    return max(2 * cases, 1)


def split_runs(runs: int, cases: int) -> tuple[int, list[int]]:
    """(serviceable runs, runs of each fault case) of exactly ``runs`` runs in all.

    The serviceable runs are the larger half, ``runs - runs // 2``; the other
    ``runs // 2`` are shared over the cases, the first ``(runs // 2) % cases``
    cases getting one more than the others.  Without fault cases every run
    is serviceable.
    """
    if runs < min_runs(cases):
        raise ValueError(f"{runs} runs are too few: one run of each of the {cases} fault cases and as many "
                         f"serviceable runs need at least {min_runs(cases)}")
    if not cases:
        return runs, []
    faulty = runs // 2
    share, extra = divmod(faulty, cases)
    return runs - faulty, [share + (1 if c < extra else 0) for c in range(cases)]


def calibrate(
    profile: DriveProfile,
    *,
    runs: int = DEFAULT_RUNS,
    seed: int = 0,
    duration: float = DEFAULT_DURATION,
    margin: float = DEFAULT_MARGIN,
    false_alarm_rate: float | None = None,
    cases: Sequence[FaultCase] | None = None,
    healthy_runs: int | None = None,
    runs_per_case: int | None = None,
    run_batches: Callable[[list[Batch], Callable[[int], None] | None], list[RunResult]] = run_serially,
    progress: Callable[[int, int], None] | None = None,
) -> Calibration:
    """Simulate the serviceable and the faulty spaces of ``profile``, place gamma, tabulate detection.

    The serviceable runs draw their parameters within ``profile.tolerances``.
    ``runs`` in all are split by ``split_runs`` unless ``healthy_runs`` and
    ``runs_per_case`` (the same for every case) say otherwise.  ``progress(steps_done, steps_total)``
    is called as batches advance.  ``run_batches`` runs the simulation
    batches (default: one after the other, here); the result does not
    depend on how.
    """
    cases = list(default_fault_cases(profile) if cases is None else cases)
    if healthy_runs is None or runs_per_case is None:
        n_healthy, per_case = split_runs(runs, len(cases))
    if healthy_runs is not None:
        n_healthy = healthy_runs
    if runs_per_case is not None:
        per_case = [runs_per_case] * len(cases)
    if n_healthy < 1:
        raise ValueError("calibration needs at least one serviceable run")
    if not duration > 0.0:
        raise ValueError(f"duration must be positive; got {duration}")
    steps = int(round(duration / profile.step))
    trajectory = run_trajectory(profile, duration)
    total = (n_healthy + sum(per_case)) * steps
    done = 0

    def advance(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total)

    serviceable_runs = healthy_specs(profile, n_healthy, seed, profile.tolerances)
    healthy = run_batches(make_batches(profile, trajectory, steps, serviceable_runs, None), advance)
    healthy_c = np.array([r.c for r in healthy])
    gamma, bound = choose_gamma(healthy_c, margin, false_alarm_rate)
    judged_profile = replace(profile, gamma=gamma)
    faulty_runs = faulty_specs(profile, cases, per_case, seed, profile.tolerances, duration)
    faulty = run_batches(make_batches(judged_profile, trajectory, steps, faulty_runs, gamma), advance)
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
        margin=margin, false_alarm_rate=false_alarm_rate, tolerances=profile.tolerances,
        gamma=gamma, bound=bound, previous_gamma=profile.gamma,
        false_alarms=int(np.count_nonzero(healthy_c <= gamma)),
        healthy_c=healthy_c, healthy_c_time=np.array([r.c_time for r in healthy]),
        healthy_stalled=int(sum(r.stalled for r in healthy)), healthy_judged=int(sum(r.judged for r in healthy)),
        rows=rows, faulty_c=np.array([r.c for r in faulty]), faulty_case=np.array([r.case for r in faulty]),
        decision=profile.decision,
        criterion=criterion,
    )
    return result
