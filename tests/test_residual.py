"""The residual detector: the chi-square threshold, no raise on serviceable drives, sensor faults caught."""

import math
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.calibration_runs import draw_motor, run_trajectory
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.detectors.residual import FALSE_ALARM_SIGMAS, WINDOW, ResidualDetector, chi_square_quantile
from dcdiag_daemon.core.diagnosis import DriveDiagnosis
from dcdiag_daemon.core.estimator import StateEstimator
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.profile import MotorParameters
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES


def test_chi_square_quantile_against_the_table():
    # chi-square tables (e.g. NIST/SEMATECH e-Handbook 1.3.6.7.4): 100 dof, upper 0.001: 149.449;
    # 50 dof, upper 0.01: 76.154 (the normal quantiles 3.0902 and 2.3263)
    assert chi_square_quantile(100, 3.0902) == pytest.approx(149.449, rel=1e-3)
    assert chi_square_quantile(50, 2.3263) == pytest.approx(76.154, rel=2e-3)


def simulated(profile_name, runs, seconds, faults=(), seed=9):
    profile = replace(load_profile(DRIVES / f"{profile_name}.yaml"), frames=None)
    rng = np.random.default_rng(seed)
    motors = [draw_motor(profile.tolerances, profile.motor, rng) for _ in range(runs)]
    true = MotorParameters(**{f: np.array([getattr(m, f) for m in motors]) for f in ("R", "L", "kE", "kM", "J", "kfr")})
    sim = DriveSimulator(profile, run_trajectory(profile, seconds), runs=runs, true_motor=true, seed=seed,
                         faults=faults)
    return profile, sim.run(int(round(seconds / profile.step)))


def events(profile, tel, run):
    diagnosis = DriveDiagnosis(profile, 0.0)
    out = []
    for k in range(tel.time.size):
        out += diagnosis.observe(Sample(tel.time[k], tel.current[run, k], tel.speed[run, k], tel.position[run, k],
                                        tel.planned_speed[k], tel.voltage[run, k]))
    return out


@pytest.mark.parametrize("name", ["x-axis", "z-axis"])
def test_serviceable_drives_within_their_bands_raise_nothing(name):
    profile, tel = simulated(name, runs=2, seconds=10.0)
    for run in range(2):
        assert events(profile, tel, run) == []


@pytest.mark.parametrize("spec, within", [("speed-sensor:dropout@2s", 0.02), ("current-sensor:dropout@2s", 0.02),
                                          ("speed-sensor:gain:x1.05@2s", 0.15)])
def test_sensor_faults_on_a_moving_axis_raise_residual(spec, within):
    profile, tel = simulated("x-axis", runs=1, seconds=2.5, faults=[parse_fault(spec)])
    # at 2 s the cnc cycle's x axis cruises back at -150 rad/s
    raises = [e for e in events(profile, tel, 0) if e.kind is FaultKind.RESIDUAL and e.transition is Transition.RAISE]
    assert raises and 2.0 <= raises[0].time <= 2.0 + within and raises[0].value > 1.0


def test_a_missing_reading_starts_the_window_afresh():
    profile = replace(load_profile(DRIVES / "x-axis.yaml"), frames=None)
    estimator = StateEstimator(profile)
    detector = ResidualDetector(profile, estimator)
    readings = [Sample(k * 1e-3, 1.0, 100.0, 0.1 * k, 100.0, 30.9) for k in range(WINDOW + 2)]
    for s in readings:
        estimator.update(s)
        judgement = detector.judge(s)
    assert judgement.passed is not None  # the window filled
    gap = Sample(0.06, 1.0, math.nan, 6.0, 100.0, 30.9)
    estimator.update(gap)
    assert detector.judge(gap).passed is None
    after = Sample(0.061, 1.0, 100.0, 6.1, 100.0, 30.9)
    estimator.update(after)
    assert detector.judge(after).reason == "filling"


def test_a_pass_after_a_failure_in_the_same_stretch_of_the_plan_is_not_judged_afresh_until_the_load_is_back():
    # the innovations and the load estimate set by hand: the estimator only carries them.  x axis: nominal
    # 150 rad/s, omega_min 8: a steady plan at 100 rad/s is bit 0 (steady, at or above 75), at 30 rad/s bit 2
    # (steady, 18.75 to 37.5)
    profile = replace(load_profile(DRIVES / "x-axis.yaml"), frames=None)
    estimator = StateEstimator(profile)
    detector = ResidualDetector(profile, estimator)
    threshold = chi_square_quantile(3 * WINDOW, FALSE_ALARM_SIGMAS)
    estimator._p33 = 0.01  # sigma of M^ 0.1 N*m: 3 sigma of a difference of two is 3 * sqrt(0.02) = 0.42

    def judge(nu_current, planned, load=1.0):
        estimator.valid, estimator.nu_speed, estimator.nu_position = True, 0.0, 0.0
        estimator.nu_current, estimator.load = nu_current, load
        return detector.judge(Sample(0.0, 0.0, planned, 0.0, planned, 0.0))

    out = [judge(1.0, 100.0) for _ in range(WINDOW)]  # a window sum of 50, far below the threshold (~255)
    assert out[-1].passed and out[-1].condition == 1 << 0
    burst = judge(math.sqrt(2.0 * threshold), 100.0, load=3.0)  # one step's square twice the threshold
    assert not burst.passed and burst.condition == 1 << 0
    out = [judge(0.0, 100.0, load=3.0) for _ in range(WINDOW)]
    assert [j.passed for j in out] == [False] * (WINDOW - 1) + [True]
    # the burst has left the window, the plan unchanged, M^ 2 N*m above its level before: the window fits
    # again, as one does once the state estimator has learnt a jam's torque as a load; no evidence
    assert out[-1].condition == 1 << 0 and not out[-1].afresh and out[-1].reason == "after a failure"
    assert not judge(0.0, 100.0, load=1.0 + 0.45).afresh  # 0.45 N*m off: still beyond 3 sigma
    # the jam is gone, the filter gives the load back: the stretch ends, and stays ended when M^ moves again
    assert judge(0.0, 100.0, load=1.0 + 0.4).afresh
    assert judge(0.0, 100.0, load=3.0).afresh
    # another failure, then the plan slows to the feed: once the feed's steps carry the window's sum, a
    # stretch of another condition, judged afresh whatever the load
    assert not judge(math.sqrt(2.0 * threshold), 100.0, load=3.0).passed
    out = [judge(0.0, 100.0, load=5.0) for _ in range(WINDOW)]
    assert out[-1].passed and not out[-1].afresh
    out = [judge(1.0, 30.0, load=5.0) for _ in range(WINDOW)]
    assert all(j.passed for j in out)
    # the plan's step from 100 to 30 rad/s is slowing down (bit 2 * 6 + 2), and the window's whole sum
    assert out[0].condition == 1 << 14 and out[0].afresh
    assert out[-1].condition == 1 << 2 and out[-1].afresh


def test_the_condition_named_is_that_whose_steps_carry_the_most_of_the_window():
    # against a plain count over the window: random innovations on a plan that steps between speeds in runs
    from dcdiag_daemon.core.decision import PlanConditions

    profile = replace(load_profile(DRIVES / "x-axis.yaml"), frames=None)
    estimator = StateEstimator(profile)
    detector = ResidualDetector(profile, estimator)
    conditions = PlanConditions(profile)
    rng = np.random.default_rng(4)
    plan = np.repeat(rng.choice([0.0, 5.0, 30.0, -30.0, 100.0, -150.0], size=200), rng.integers(1, 40, size=200))
    steps, named = [], []
    for k, planned in enumerate(plan):
        nu = rng.normal(size=3) * rng.choice([1.0, 3.0])
        estimator.valid, estimator.load = True, 0.0
        estimator.nu_current, estimator.nu_speed, estimator.nu_position = nu
        judgement = detector.judge(Sample(k * 1e-3, 0.0, planned, 0.0, planned, 0.0))
        steps.append((conditions.index(plan[k - 1] if k else planned, planned), float(nu @ nu)))
        if k >= WINDOW - 1:
            sums: dict[int, float] = {}
            for c, square in steps[-WINDOW:]:
                sums[c] = sums.get(c, 0.0) + square
            named.append((judgement.condition, 1 << max(sums, key=sums.get)))
    assert len(named) > 3000 and len({n for n, _ in named}) >= 5
    assert [n for n, _ in named] == [m for _, m in named]
