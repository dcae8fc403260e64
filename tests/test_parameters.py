"""Online estimates of both equations, the isolation's signature fit, and the cause kinds named on simulated faults."""

import math
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.calibration_runs import run_trajectory
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import DriveDiagnosis
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.isolation import CURRENT_GAIN, SIGNATURES, SPEED_GAIN, _factor, _solve
from dcdiag_daemon.core.parameters import (KE_INDEX, KM_J_INDEX, OFFSET_INDEX, R_INDEX, ElectricalEstimate,
                                           MechanicalEstimate)
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES

X_AXIS = replace(load_profile(DRIVES / "x-axis.yaml"), frames=None)


def samples(tel, run=0):
    for k in range(tel.time.size):
        yield Sample(tel.time[k], tel.current[run, k], tel.speed[run, k], tel.position[run, k],
                     tel.planned_speed[k], tel.voltage[run, k])


def simulate(seconds, faults=(), true_motor=None, seed=13, profile=X_AXIS):
    sim = DriveSimulator(profile, run_trajectory(profile, seconds), runs=1, seed=seed, faults=faults,
                         true_motor=true_motor)
    return sim.run(int(round(seconds / profile.step)))


def diagnose(tel, profile=X_AXIS):
    diagnosis = DriveDiagnosis(profile, 0.0)
    events = []
    for s in samples(tel):
        events += diagnosis.observe(s)
    return diagnosis, events


def cause_raises(events):
    return [e for e in events if e.kind >= FaultKind.RESISTANCE and e.transition is Transition.RAISE]


def test_signatures_by_hand():
    # current gain g = +10 %: R and kM/J by 1/1.1 (-9.09 %), kE and kfr/J unchanged; unit covariance
    x = [1 / 1.1 - 1, 0.0, 0.0, 1 / 1.1 - 1, 0.0]
    eye = [[1.0 if i == j else 0.0 for j in range(5)] for i in range(5)]
    d = SIGNATURES[CURRENT_GAIN]
    wx, wd = _solve(_factor(eye), x), _solve(_factor(eye), d)
    size = sum(a * b for a, b in zip(d, wx)) / sum(a * b for a, b in zip(d, wd))
    assert size == pytest.approx(0.0909, abs=1e-4)  # (0.0909 + 0.0909) / 2
    # speed gain g = +5 %: kE by 1/1.05, kM/J by 1.05: its own direction fits, the flux's (same signs) does not
    x = [0.0, 1 / 1.05 - 1, 0.0, 0.05, 0.0]
    t = {}
    for h in (SPEED_GAIN, 1):
        d = SIGNATURES[h]
        dwx = sum(a * b for a, b in zip(d, x))
        t[h] = dwx * dwx / sum(a * a for a in d)
    assert t[SPEED_GAIN] == pytest.approx((0.0476 + 0.05) ** 2 / 2, rel=1e-2) and t[1] < 1e-4


def test_a_matrix_factored_once_solves_by_hand_with_a_row_swap_and_says_when_it_is_singular():
    # 0*x + 2*y = 2, x + y = 3: the first pivot is zero, the rows swap; y = 1, x = 2
    factored = _factor([[0.0, 2.0], [1.0, 1.0]])
    assert _solve(factored, [2.0, 3.0]) == [2.0, 1.0]
    # the same factors serve another right-hand side: 2*y = 4, x + y = 1 -> y = 2, x = -1
    assert _solve(factored, [4.0, 1.0]) == [-1.0, 2.0]
    # 3x3 by hand: [[2,1,0],[1,3,1],[0,1,2]] (1,1,1)^T = (3,5,3)
    assert _solve(_factor([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]]), [3.0, 5.0, 3.0]) == \
        pytest.approx([1.0, 1.0, 1.0], rel=1e-15)
    assert _factor([[1.0, 2.0], [2.0, 4.0]]) is None


def test_a_serviceable_drive_is_estimated_after_10_s_of_cnc_and_raises_no_cause():
    m = X_AXIS.motor
    true = replace(m, R=m.R * 1.12, kE=m.kE * 0.93, kM=m.kM * 0.93, J=m.J * 1.15)
    tel = simulate(10.0, true_motor=true)
    electrical, mechanical = ElectricalEstimate(X_AXIS), MechanicalEstimate(X_AXIS)
    for s in samples(tel):
        electrical.update(s)
        mechanical.update(s)
    assert electrical.fast.theta[R_INDEX] == pytest.approx(true.R, rel=0.05)
    assert electrical.fast.theta[KE_INDEX] == pytest.approx(true.kE, rel=0.05)
    j = electrical.fast.theta[KE_INDEX] / mechanical.fast.theta[KM_J_INDEX]  # J = kM / (kM/J), kM = kE
    assert j == pytest.approx(true.J, rel=0.15)
    _, events = diagnose(tel)
    assert cause_raises(events) == []


def test_a_profile_30_percent_off_is_corrected_by_the_estimates_without_a_cause():
    m = X_AXIS.motor
    off = replace(X_AXIS, motor=replace(m, R=m.R * 1.3, kE=m.kE * 0.7, kM=m.kM * 0.7, J=m.J * 1.3))
    tel = simulate(10.0)
    diagnosis, events = diagnose(tel, off)
    assert cause_raises(events) == []
    assert diagnosis.electrical.slow.theta[R_INDEX] == pytest.approx(m.R, rel=0.05)  # not the profile's 1.17
    assert diagnosis.electrical.slow.theta[KE_INDEX] == pytest.approx(m.kE, rel=0.05)  # nor its 0.21


@pytest.mark.parametrize("spec, kind, size", [
    ("resistance:x1.2@8s", FaultKind.RESISTANCE, 0.2),
    pytest.param("demagnetisation:x0.9@8s", FaultKind.FLUX, -0.1, marks=pytest.mark.xfail(
        strict=True, reason="named flux with kE = kM -4 %: the first clean ramp after the onset moves kfr/J, whose "
        "fast covariance is the larger, before kM/J, which follows over some seconds, and the size is fitted to both "
        "(issue 12 item 4, open)")),
    # named now (the mechanical fit learns kM/J in full from a ramp whose load it knows), but its size lags as flux's
    pytest.param("current-sensor:gain:x1.1@8s", FaultKind.CURRENT_SENSOR, 0.1, marks=pytest.mark.xfail(
        strict=True, reason="named the current sensor with a gain of +4 %: kM/J's fast fit follows the gain over some "
        "seconds after the first clean ramp moved kfr/J (as flux, above)")),
    # the rows at the cnc preset's rapids, their load known since the rest before, see friction double
    ("friction:x2@8s", FaultKind.FRICTION, 1.0),
    # the first ramp from rest after the onset; the raise's J, from a fast fit still on its way, is not asserted
    ("inertia:x1.5@8s", FaultKind.INERTIA, None),
    ("lost-load:x0.5@8s", FaultKind.LOAD, None),
    ("speed-sensor:gain:x1.05@8s", FaultKind.SPEED_SENSOR, 0.05),
    ("position-sensor:stuck@8s", FaultKind.POSITION_SENSOR, None),
    ("speed-sensor:stuck@8s", FaultKind.SPEED_SENSOR, None),
])
def test_a_catalogue_fault_is_named_by_its_cause_kind(spec, kind, size):
    tel = simulate(12.0, faults=[parse_fault(spec)])
    _, events = diagnose(tel)
    raises = cause_raises(events)
    assert raises and raises[0].kind == kind, [(e.kind, e.cause) for e in raises]
    assert 8.0 < raises[0].time <= 11.0
    if size is not None:
        assert raises[0].value == pytest.approx(size, abs=0.5 * abs(size))
        assert "% +- " in raises[0].cause and "(2 sigma" in raises[0].cause


def servo_cruise_causes():
    """The detection campaign's case (bench/detection.py, seed 0, serviceable run 0 of the 100 W servo): 20 s of
    cruise, the load stepping at one speed; the cause raises."""
    from bench.identify import motors

    [servo] = [replace(p, frames=None, trajectory="cruise") for p in motors() if p.name == "servo-100W"]
    true = replace(servo.motor, R=2.658, kE=0.06578, kM=0.06578, J=3.469e-5, kfr=2.138e-6)
    sim = DriveSimulator(servo, run_trajectory(servo, 20.0), runs=1, seed=13, true_motor=true)
    _, events = diagnose(sim.run(20000), servo)
    return cause_raises(events)


def test_a_serviceable_servo_on_cruise_raises_no_mechanical_cause():
    # a load step's transient, read as kM/J, made kM/J collapse: an overload of 10 times the stall torque, or
    # J +84 %, in every such run.  No longer (the mechanical fit learns in commanded accelerations only).
    mechanical = (FaultKind.FRICTION, FaultKind.INERTIA, FaultKind.LOAD)
    assert [e for e in servo_cruise_causes() if e.kind in mechanical] == []


def test_a_serviceable_servo_on_cruise_raises_no_cause_at_all():
    # it raised a speed gain of -12 % after its first stop: its electrical level had kE near 0 (next test)
    assert servo_cruise_causes() == []


def test_a_load_that_steps_at_the_end_of_a_ramp_is_no_friction():
    # the z axis's friction at nominal speed is 4.5 % of its stall torque; the cruise's first load, 10 % of stall,
    # starts where the ramp from rest ends.  At that speed the two are the same torque: the ramp's rows, which the
    # load did not touch and friction would have (in proportion to their speed), tell them apart.  Taken as
    # friction where the departure was within the profile's friction, it raised a friction change at the second
    # cycle's first cruise in 13 of 100 serviceable runs of the detection campaign, this drive among them (its run 5)
    z = replace(load_profile(DRIVES / "z-axis.yaml"), frames=None, trajectory="cruise")
    m = z.motor
    true = replace(m, R=1.075 * m.R, L=0.955 * m.L, kE=1.096 * m.kE, kM=1.096 * m.kM, J=1.151 * m.J, kfr=1.195 * m.kfr)
    sim = DriveSimulator(z, run_trajectory(z, 20.0), runs=1, seed=13, true_motor=true)
    diagnosis, events = diagnose(sim.run(20000), z)
    assert cause_raises(events) == []
    assert diagnosis.mechanical.fast.theta[KM_J_INDEX] == pytest.approx(true.kM / true.J, rel=0.05)


def test_a_jam_let_go_as_a_move_begins_is_no_change_of_inertia():
    # the demo's jam (--demo: the y axis held by 1.5 times its stall torque for 1 s): at rest the load read is the
    # jam's hold, kM*I; let go as the next move begins, every row of that move departs alike from that load.  Taken
    # for a change of friction (the likelier of a step at the move's end or a friction), the move was learnt in
    # full, kM/J fell by 94 % and the drive raised J +58 % at 8.9 s, long after the jam
    y = replace(load_profile(DRIVES / "y-axis.yaml"), frames=None)
    stall = y.motor.kM * y.limits.current
    tel = simulate(12.0, faults=[parse_fault(f"jam:{1.5 * stall:g}Nm@4.1s-5.1s")], profile=y)
    diagnosis, events = diagnose(tel, y)
    assert [e.kind for e in cause_raises(events)] == [FaultKind.LOAD]  # the overload, while jammed
    assert diagnosis.mechanical.fast.theta[KM_J_INDEX] == pytest.approx(y.motor.kM / y.motor.J, rel=0.05)


def test_the_servo_tells_kE_from_U0_on_its_first_short_ramp():
    # The servo's first ramp (0.1-0.13 s) is 3 electrical rows, held with the rows at rest before it until their
    # information passes the excitation test.  Dropped, they left kE to the cruise after, at one speed: kE went
    # to 0 within 0.4 s and U0 took the back-EMF, about 20 V.  Kept and joined, kE and R are those of the true
    # motor and U0 is 0, as the cruise's rows say nothing against them.
    from bench.identify import motors

    [servo] = [replace(p, frames=None, trajectory="cruise") for p in motors() if p.name == "servo-100W"]
    true = replace(servo.motor, R=2.658, kE=0.06578, kM=0.06578, J=3.469e-5, kfr=2.138e-6)
    sim = DriveSimulator(servo, run_trajectory(servo, 1.5), runs=1, seed=13, true_motor=true)
    electrical = ElectricalEstimate(servo)
    for s in samples(sim.run(1500)):
        electrical.update(s)
    assert electrical.slow.theta[KE_INDEX] == pytest.approx(true.kE, rel=0.01)
    assert electrical.slow.theta[R_INDEX] == pytest.approx(true.R, rel=0.02)
    assert abs(electrical.slow.theta[OFFSET_INDEX]) < 0.01 * true.kE * servo.nominal_speed


def test_a_cruise_without_excitation_holds_the_estimates():
    # 100 s at one speed and one current: I, omega and dI are proportional, R and kE cannot be told apart
    m, rng = X_AXIS.motor, np.random.default_rng(4)
    estimate = ElectricalEstimate(X_AXIS)
    for s in samples(simulate(3.0)):
        estimate.update(s)  # learn on the cnc cycle first
    before = [estimate.fast.theta[R_INDEX], estimate.fast.theta[KE_INDEX]]
    i, w = 2.0, 100.0
    u = m.R * i + m.kE * w
    for k in range(100_000):
        estimate.update(Sample(3.0 + k * 1e-3, i * (1 + 0.01 / 3 * rng.standard_normal()),
                               w * (1 + 0.01 / 3 * rng.standard_normal()), 0.0, w, u))
        assert not estimate.changing
    after = [estimate.fast.theta[R_INDEX], estimate.fast.theta[KE_INDEX]]
    assert after == pytest.approx(before, rel=0.01)  # no drift on noise


def test_nan_readings_and_a_stopped_voltage_leave_the_estimates_finite_and_raise_no_cause():
    diagnosis = DriveDiagnosis(X_AXIS, 0.0)
    events = []
    for k, s in enumerate(samples(simulate(3.0))):
        if k >= 2000:
            s = Sample(s.time, math.nan if k % 3 == 0 else s.current, s.speed, s.position, s.planned_speed,
                       math.inf if k % 2 else math.nan)
        events += diagnosis.observe(s)
    assert all(map(math.isfinite, diagnosis.electrical.fast.theta))
    assert all(map(math.isfinite, diagnosis.mechanical.fast.theta))
    assert cause_raises(events) == []
