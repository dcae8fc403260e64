"""Online estimates of R, L, kE and the change test: convergence, a change named, holding without excitation."""

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.calibration_runs import run_trajectory
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.parameters import KE_INDEX, R_INDEX, ElectricalEstimate
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES

X_AXIS = replace(load_profile(DRIVES / "x-axis.yaml"), frames=None)


def feed(estimate, tel, run=0, until=None):
    """Feed the steps; returns the times at which the estimate started seeing a change."""
    starts, was = [], False
    for k in range(tel.time.size if until is None else until):
        estimate.update(Sample(tel.time[k], tel.current[run, k], tel.speed[run, k], tel.position[run, k],
                               tel.planned_speed[k], tel.voltage[run, k]))
        if estimate.changing and not was:
            starts.append(float(tel.time[k]))
        was = estimate.changing
    return starts


def simulate(seconds, faults=(), true_motor=None, seed=13):
    sim = DriveSimulator(X_AXIS, run_trajectory(X_AXIS, seconds), runs=1, seed=seed, faults=faults,
                         true_motor=true_motor)
    return sim.run(int(round(seconds / X_AXIS.step)))


def test_a_serviceable_drive_is_estimated_within_5_percent_after_10_s_of_cnc_and_sees_no_change():
    true = replace(X_AXIS.motor, R=X_AXIS.motor.R * 1.12, kE=X_AXIS.motor.kE * 0.93, kM=X_AXIS.motor.kM * 0.93)
    tel = simulate(10.0, true_motor=true)
    estimate = ElectricalEstimate(X_AXIS)
    assert feed(estimate, tel) == []
    assert estimate.fast.theta[R_INDEX] == pytest.approx(true.R, rel=0.05)
    assert estimate.fast.theta[KE_INDEX] == pytest.approx(true.kE, rel=0.05)


def test_a_profile_30_percent_off_is_corrected_by_the_estimates_without_a_change():
    off = replace(X_AXIS, motor=replace(X_AXIS.motor, R=X_AXIS.motor.R * 1.3, kE=X_AXIS.motor.kE * 0.7,
                                        kM=X_AXIS.motor.kM * 0.7))
    tel = simulate(10.0)
    estimate = ElectricalEstimate(off)
    assert feed(estimate, tel) == []
    assert estimate.slow.theta[R_INDEX] == pytest.approx(X_AXIS.motor.R, rel=0.05)  # not the profile's 1.17
    assert estimate.slow.theta[KE_INDEX] == pytest.approx(X_AXIS.motor.kE, rel=0.05)  # nor its 0.21


@pytest.mark.parametrize("spec, index, sign", [("resistance:x1.2@10s", R_INDEX, 1.0),
                                               ("demagnetisation:x0.9@10s", KE_INDEX, -1.0)])
def test_a_step_of_r_or_ke_is_seen_as_a_change_within_2_s_and_stays_seen(spec, index, sign):
    tel = simulate(20.0, faults=[parse_fault(spec)])
    estimate = ElectricalEstimate(X_AXIS)
    starts = feed(estimate, tel)
    assert len(starts) == 1 and 10.0 < starts[0] <= 12.0  # one change, persisting to the end of the run
    assert estimate.changing and sign * estimate.relative[index] > 0.05
    other = KE_INDEX if index == R_INDEX else R_INDEX
    assert abs(estimate.z[other]) < abs(estimate.z[index])  # it names the parameter that moved


def test_a_cruise_without_excitation_holds_the_estimates():
    # 100 s at one speed and one current: I, omega and dI are proportional, R and kE cannot be told apart
    m, rng = X_AXIS.motor, np.random.default_rng(4)
    estimate = ElectricalEstimate(X_AXIS)
    tel = simulate(3.0)
    feed(estimate, tel)  # learn on the cnc cycle first
    before = [estimate.fast.theta[R_INDEX], estimate.fast.theta[KE_INDEX]]
    i, w = 2.0, 100.0
    u = m.R * i + m.kE * w
    for k in range(100_000):
        s = Sample(3.0 + k * 1e-3, i * (1 + 0.01 / 3 * rng.standard_normal()), w * (1 + 0.01 / 3 * rng.standard_normal()),
                   0.0, w, u)
        estimate.update(s)
        assert not estimate.changing
    assert not estimate.fast.excited  # the cycle's information forgotten, the fits hold
    after = [estimate.fast.theta[R_INDEX], estimate.fast.theta[KE_INDEX]]
    assert after == pytest.approx(before, rel=0.01)  # no drift on noise


def test_nan_readings_and_a_stopped_voltage_leave_the_estimates_finite():
    tel = simulate(3.0)
    estimate = ElectricalEstimate(X_AXIS)
    feed(estimate, tel, until=2000)
    for k in range(50):
        estimate.update(Sample(2.0 + k * 1e-3, math.nan, 100.0, 0.0, 100.0, math.inf if k % 2 else math.nan))
    assert all(map(math.isfinite, estimate.fast.theta)) and not estimate.changing


def test_the_daemon_names_the_resistance_change_with_its_size():
    from dcdiag_daemon.core.decision import FaultKind, Transition
    from dcdiag_daemon.core.diagnosis import DriveDiagnosis

    tel = simulate(14.0, faults=[parse_fault("resistance:x1.2@10s")])
    diagnosis = DriveDiagnosis(X_AXIS, 0.0)
    events = []
    for k in range(tel.time.size):
        events += diagnosis.observe(Sample(tel.time[k], tel.current[0, k], tel.speed[0, k], tel.position[0, k],
                                           tel.planned_speed[k], tel.voltage[0, k]))
    named = [(e.kind, e.transition) for e in events]
    assert named == [(FaultKind.RESISTANCE, Transition.RAISE)]  # raised once, still raised at the end
    # raised on the change seen so far (the fast fit still on its way), which ends at the true +20 %
    assert 10.0 < events[0].time <= 12.0 and 0.05 < events[0].value <= 0.2
    assert diagnosis.electrical.relative[R_INDEX] == pytest.approx(0.2, abs=0.02)
    from dcdiag_daemon.status import describe_event

    _, line = describe_event(X_AXIS, events[0])
    assert re.search(r"RAISE x-axis \(node 1\) resistance: R \+\d+ % \+- [\d.]+ % \(2 sigma; 0\.\d+ -> [\d.]+ ohm\)", line)
