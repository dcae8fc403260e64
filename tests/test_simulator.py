"""The drive simulator: expm, the exact discretisation, the controller, faults, noise, batches.

Expected values come from closed forms and hand computation with Isermann's
DC motor: R = 1.52 ohm, L = 6.82 mH, kE = kM = 0.33, J = 1.92e-3 kg*m^2,
kfr = 0.36e-3 N*m*s/rad, limits 8 A, 70 V, 200 rad/s, T = 0.5 ms.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.profile import DriveProfile, Limits, MotorParameters
from dcdiag_daemon.core.simulator import ControllerGains, DriveSimulator, expm, zero_order_hold
from dcdiag_daemon.core.trajectory import Trajectory, preset

from .conftest import make_profile

ISERMANN = make_profile(step=0.5e-3, name="isermann")  # Isermann's motor, as in conftest
LARGE = make_profile(
    motor=MotorParameters(R=0.12, L=2.4e-3, kE=1.1, kM=1.1, J=0.06, kfr=0.015),
    name="large", node_id=2, nominal_speed=200.0, nominal_voltage=240.0,
    limits=Limits(current=60.0, voltage=260.0, speed=240.0),
)
M = ISERMANN.motor
T = ISERMANN.step


def steps(seconds: float, profile: DriveProfile = ISERMANN) -> int:
    return round(seconds / profile.step)


def window(record, t0: float, t1: float) -> np.ndarray:
    """Mask of the samples with t0 <= t < t1."""
    return (record.time >= t0 - 1e-9) & (record.time < t1 - 1e-9)


# --- expm against closed forms ---------------------------------------------------------


def test_expm_of_a_diagonal_matrix_exponentiates_the_diagonal():
    np.testing.assert_allclose(expm(np.diag([-3.0, 0.5, 7.0])), np.diag(np.exp([-3.0, 0.5, 7.0])), rtol=1e-14)


@pytest.mark.parametrize("theta", [0.3, 2.0, 40.0])
def test_expm_of_a_rotation_generator_is_the_rotation(theta):
    c, s = math.cos(theta), math.sin(theta)
    np.testing.assert_allclose(expm([[0.0, theta], [-theta, 0.0]]), [[c, s], [-s, c]], atol=1e-12)


def test_expm_of_a_first_order_system_with_input_is_its_zero_order_hold():
    # d/dt [x, u] = [[-a, b], [0, 0]] [x, u]: x(t) = e^{-at} x0 + b (1 - e^{-at}) / a u0
    a, b, t = 222.87, 146.6, 5e-5
    e = math.exp(-a * t)
    np.testing.assert_allclose(expm(np.array([[-a, b], [0.0, 0.0]]) * t), [[e, b * (1 - e) / a], [0, 1]], rtol=1e-14)


def test_expm_of_a_nilpotent_matrix_is_its_finite_series():
    n = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(expm(n), [[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]], rtol=1e-15)


def test_expm_of_a_stack_is_each_matrix_exponentiated():
    stack = np.array([np.diag([1.0, -1.0]), [[0.0, 50.0], [-50.0, 0.0]]])
    np.testing.assert_allclose(expm(stack), [expm(stack[0]), expm(stack[1])], rtol=1e-15)


def test_expm_refuses_non_square_or_non_finite_input():
    with pytest.raises(ValueError, match="square"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        expm([[np.nan]])


# --- the exact discretisation ------------------------------------------------------------


def motor_arrays(motor: MotorParameters) -> dict[str, np.ndarray]:
    return {name: np.array([getattr(motor, name)]) for name in ("R", "L", "kE", "kM", "J", "kfr")}


def test_discrete_steady_state_under_constant_voltage_is_the_motors():
    # 0 = -R I - kE w + U, 0 = kM I - kfr w  =>  w = kM U / (R kfr + kE kM) = 180.910 rad/s at 60 V
    d = zero_order_hold(motor_arrays(M), 5e-5)
    a2, b2 = d.a[0, :2, :2], d.b[0, :2]
    current, speed = np.linalg.solve(np.eye(2) - a2, b2 * 60.0)
    assert speed == pytest.approx(0.33 * 60.0 / (1.52 * 0.36e-3 + 0.33 * 0.33), rel=1e-10)
    assert current == pytest.approx(0.36e-3 * speed / 0.33, rel=1e-10)


def test_discrete_current_of_a_held_rotor_rises_as_the_rl_circuit():
    # With an immense inertia the rotor does not move: I(h) = U/R (1 - exp(-R h / L))
    d = zero_order_hold(motor_arrays(replace(M, J=1e12)), 1e-3)
    assert d.b[0, 0] == pytest.approx((1 - math.exp(-1.52e-3 / 6.82e-3)) / 1.52, rel=1e-9)
    assert d.rest_gain[0] == pytest.approx((1 - math.exp(-1.52e-3 / 6.82e-3)) / 1.52, rel=1e-14)


def test_discrete_load_torque_decelerates_a_dead_motor_by_m_over_j():
    # Over a short step from rest with U = 0: w(h) ~ -M h / J, phi(h) ~ -M h^2 / (2 J)
    h = 1e-6
    d = zero_order_hold(motor_arrays(M), h)
    assert d.c[0, 1] == pytest.approx(-h / 1.92e-3, rel=1e-3)
    assert d.c[0, 2] == pytest.approx(-h * h / (2 * 1.92e-3), rel=1e-3)


# --- shared scenarios: one batch on one trajectory, several faults --------------------

HOLD_100 = Trajectory().ramp_to(100.0, 500.0).hold(1.8).ramp_to(0.0, 500.0).dwell(0.1)
"""0.2 s ramp to 100 rad/s, cruise to 2.0 s, ramp down to 2.2 s, dwell to 2.3 s."""
SCENARIOS = [
    [],
    ["friction:x3@1s"],
    ["friction:x3@0.6s-1.2s"],
    ["jam:1Nm@0.6s"],
    ["speed-sensor:stuck@1.5s"],
    ["speed-sensor:gain:x1.1@1.5s-1.8s"],
    ["current-sensor:offset:0.5A@1.5s"],
    ["position-sensor:dropout@1.5s"],
]
HEALTHY, FRICTION, FRICTION_ENDED, SMALL_JAM, STUCK, GAIN, OFFSET, DROPOUT = range(len(SCENARIOS))
I_FRICTION_100 = 0.36e-3 * 100.0 / 0.33  # kfr w / kM = 0.10909 A


@pytest.fixture(scope="module")
def scenarios():
    faults = [[parse_fault(s) for s in run] for run in SCENARIOS]
    # Every run gets the same seed, hence the same noise: sensor faults compare exactly.
    sim = DriveSimulator(ISERMANN, HOLD_100, runs=len(faults), faults=faults, seed=[7] * len(faults))
    return sim.run(steps(HOLD_100.duration))


def test_steady_current_at_constant_speed_balances_friction(scenarios):
    cruise = window(scenarios, 0.5, 1.0)
    assert scenarios.true_current[HEALTHY, cruise].mean() == pytest.approx(I_FRICTION_100, rel=1e-4)
    assert scenarios.current[HEALTHY, cruise].mean() == pytest.approx(I_FRICTION_100, rel=1e-3)


def test_steady_voltage_is_resistive_drop_plus_back_emf(scenarios):
    cruise = window(scenarios, 0.5, 1.0)
    expected = 1.52 * I_FRICTION_100 + 0.33 * 100.0  # 33.166 V
    assert scenarios.voltage[HEALTHY, cruise].mean() == pytest.approx(expected, rel=1e-5)


def test_friction_x3_raises_the_steady_current_by_twice_kfr_w_over_km(scenarios):
    before, after = window(scenarios, 0.5, 1.0), window(scenarios, 1.5, 2.0)
    rise = scenarios.true_current[FRICTION, after].mean() - scenarios.true_current[FRICTION, before].mean()
    assert rise == pytest.approx(2 * I_FRICTION_100, rel=1e-3)


def test_a_fault_with_an_end_time_stops_at_its_end(scenarios):
    during, after = window(scenarios, 0.9, 1.2), window(scenarios, 1.5, 2.0)
    assert scenarios.true_current[FRICTION_ENDED, during].mean() == pytest.approx(3 * I_FRICTION_100, rel=1e-3)
    assert scenarios.true_current[FRICTION_ENDED, after].mean() == pytest.approx(I_FRICTION_100, rel=1e-3)


def test_a_jam_the_motor_overcomes_costs_its_torque_in_current(scenarios):
    # kM I = kfr w + 1 N*m  =>  I = (0.036 + 1) / 0.33 = 3.1394 A, at the commanded speed
    after = window(scenarios, 1.2, 2.0)
    assert scenarios.true_current[SMALL_JAM, after].mean() == pytest.approx(1.036 / 0.33, rel=1e-4)
    np.testing.assert_allclose(scenarios.true_speed[SMALL_JAM, after], 100.0, rtol=1e-3)


def test_stuck_speed_sensor_freezes_its_reading_at_fault_start(scenarios):
    after = window(scenarios, 1.5, 2.3)
    first = np.flatnonzero(after)[0]
    assert scenarios.time[first] == pytest.approx(1.5)
    assert np.all(scenarios.speed[STUCK, after] == scenarios.speed[HEALTHY, first])
    assert np.ptp(scenarios.true_speed[STUCK, after]) > 99.0  # while the drive ramps down to rest


def test_speed_gain_x1_1_scales_the_reading_while_active(scenarios):
    during = window(scenarios, 1.5, 1.8)
    np.testing.assert_allclose(scenarios.speed[GAIN, during], 1.1 * scenarios.speed[HEALTHY, during], rtol=1e-15)
    np.testing.assert_array_equal(scenarios.speed[GAIN, ~during], scenarios.speed[HEALTHY, ~during])


def test_current_offset_adds_amperes_and_dropout_reads_zero(scenarios):
    after = window(scenarios, 1.5, 2.3)
    np.testing.assert_allclose(scenarios.current[OFFSET, after], scenarios.current[HEALTHY, after] + 0.5)
    assert np.all(scenarios.position[DROPOUT, after] == 0.0)
    assert np.all(scenarios.position[DROPOUT, ~after] == scenarios.position[HEALTHY, ~after])


def test_sensor_faults_do_not_touch_the_drive(scenarios):
    for run in (STUCK, GAIN, OFFSET, DROPOUT):
        np.testing.assert_array_equal(scenarios.true_speed[run], scenarios.true_speed[HEALTHY])


def test_relative_measurement_errors_have_sigma_h_over_3(scenarios):
    # eq. 8: y = x (1 + e), e ~ N(0, (0.01/3)^2); 1000 samples give sigma to about 2 %
    cruise = window(scenarios, 0.5, 1.0)
    for measured, true in [
        (scenarios.current, scenarios.true_current),
        (scenarios.speed, scenarios.true_speed),
        (scenarios.position, scenarios.true_position),
    ]:
        e = measured[HEALTHY, cruise] / true[HEALTHY, cruise] - 1.0
        assert e.std() == pytest.approx(0.01 / 3, rel=0.1)
        assert abs(e.mean()) < 4 * 0.01 / 3 / math.sqrt(e.size)


# --- the controller --------------------------------------------------------------------


def cruise_windows(trajectory: Trajectory, settle: float):
    """(t0, t1, speed) of every hold at non-zero speed, from ``settle`` s after its start."""
    for i, load in enumerate(trajectory.loads):
        w0, w1 = trajectory.speeds[i], trajectory.speeds[i + 1]
        if w0 == w1 != 0.0:
            yield trajectory.times[i] + settle, trajectory.times[i + 1], w0


SERVICEABLE = [1.0, 1.15, 0.9]  # true parameters at nominal and at +-10-20 %


@pytest.mark.parametrize(
    "profile, name",
    [(ISERMANN, "ramps"), (ISERMANN, "reversal"), (ISERMANN, "cnc"), (LARGE, "cnc"), (ISERMANN, "cruise")],
)
def test_healthy_drive_tracks_its_setpoints_and_keeps_the_ratio_far_below_2(profile, name):
    trajectory = preset(name, profile)
    m = profile.motor
    s = np.array(SERVICEABLE)
    true = MotorParameters(R=m.R * s, L=m.L / s, kE=m.kE * s**0.3, kM=m.kM * s**0.3, J=m.J * s, kfr=m.kfr * s)
    sim = DriveSimulator(profile, trajectory, runs=3, true_motor=true, seed=1)
    r = sim.run(steps(trajectory.duration, profile))
    # Feed-forward keeps the lag at the corners of the ramps small; without it this is 0.4-0.8 %.
    lag = np.abs(r.true_speed - trajectory.speed(r.time))
    assert lag.max() <= 0.0035 * profile.nominal_speed
    for t0, t1, w in cruise_windows(trajectory, settle=0.05):
        cruise = window(r, t0, t1)
        assert np.all(np.abs(r.true_speed[:, cruise] - w) <= 0.01 * abs(w)), (t0, w)
    moving = np.abs(r.speed) >= profile.omega_min
    ratio = np.broadcast_to(r.planned_speed, r.speed.shape)[moving] / r.speed[moving]
    assert ratio.max() < 1.2
    assert np.abs(r.voltage).max() <= profile.limits.voltage


@pytest.mark.parametrize("profile", [ISERMANN, LARGE], ids=["isermann", "large"])
def test_a_speed_step_is_current_limited_without_windup_overshoot(profile):
    # The demand jumps to nominal speed: the drive accelerates at its current limit,
    # and integrals that waited during the limit leave no overshoot behind.
    w = profile.nominal_speed
    trajectory = Trajectory().dwell(0.01).ramp_to(w, 1e5).hold(0.5)
    r = DriveSimulator(profile, trajectory, seed=1).run(steps(trajectory.duration, profile))
    assert r.true_speed.max() <= 1.01 * w
    assert np.abs(r.true_current).max() <= 1.01 * profile.limits.current
    assert np.abs(r.true_current).max() >= 0.99 * profile.limits.current
    assert r.true_speed[0, -1] == pytest.approx(w, rel=1e-3)


def test_current_loop_zero_cancels_the_electrical_pole():
    # tick 50 us: current crossover 0.25 / tick = 5000 rad/s, speed crossover 5000 / 6 = 833 rad/s
    g = ControllerGains.tuned(M, 5e-5)
    assert g.ki_current / g.kp_current == pytest.approx(1.52 / 6.82e-3)
    assert g.kp_current == pytest.approx(6.82e-3 * 5000.0)
    assert g.kp_speed == pytest.approx(1.92e-3 * 5000.0 / 6.0 / 0.33)


def test_a_demand_beyond_the_speed_limit_is_held_at_the_limit():
    trajectory = Trajectory().ramp_to(250.0, 687.5).hold(0.3)
    r = DriveSimulator(ISERMANN, trajectory, seed=1).run(steps(trajectory.duration))
    assert r.true_speed.max() <= 1.005 * 200.0
    assert r.true_speed[0, -1] == pytest.approx(200.0, rel=1e-3)


def test_a_demand_beyond_the_voltage_limit_settles_at_the_voltage_limited_speed():
    # U_max = kE w + R I with kM I = kfr w:  w = 260 / (1.1 + 0.12 * 0.015 / 1.1) = 236.01 rad/s < 240
    trajectory = Trajectory().ramp_to(240.0, 550.0).hold(1.0)
    r = DriveSimulator(LARGE, trajectory, seed=1).run(steps(trajectory.duration, LARGE))
    late = window(r, 1.0, 1.43)
    np.testing.assert_allclose(r.true_speed[0, late], 260.0 / (1.1 + 0.12 * 0.015 / 1.1), rtol=1e-4)
    np.testing.assert_allclose(r.voltage[0, late], 260.0)


def test_a_jam_beyond_the_stall_torque_stops_the_shaft_and_never_turns_it_back():
    # stall torque kM * I_max = 2.64 N*m < 4 N*m.  Deceleration at least (4 - 2.64) / J,
    # so the shaft stops within J * 150 / 1.36 = 0.212 s; commanded to reverse, it stays held.
    trajectory = Trajectory().ramp_to(150.0, 687.5).hold(0.5).ramp_to(-150.0, 687.5).hold(0.3)
    sim = DriveSimulator(ISERMANN, trajectory, faults=[parse_fault("jam:4Nm@0.4s")], seed=2)
    r = sim.run(steps(trajectory.duration))
    speed = r.true_speed[0]
    stop = r.time[np.flatnonzero((r.time > 0.4) & (speed == 0.0))[0]]
    assert 0.85 * 0.2118 < stop - 0.4 <= 0.2118
    assert np.all(speed >= 0.0)
    held = r.time >= stop
    assert np.all(speed[held] == 0.0)
    assert np.ptp(r.true_position[0, held]) == 0.0
    assert r.true_current[0, held].min() < -7.9  # the drive pushes back at its current limit, in vain


def test_lost_load_speeds_up_the_response_by_the_inertia_factor():
    # A speed step 100 -> 150 rad/s is current-limited: t = J * 45 / (kM I_max - kfr w) + current rise.
    # Losing half the inertia halves the time; losing the load drops the current to friction.
    trajectory = Trajectory().ramp_to(100.0, 500.0).hold(1.0, load=1.0).ramp_to(150.0, 1e5).hold(0.3)
    faults = [[], [parse_fault("lost-load:x0.5@0.6s")]]
    r = DriveSimulator(ISERMANN, trajectory, runs=2, faults=faults, seed=3).run(steps(1.5))
    loaded = window(r, 0.9, 1.2)
    assert r.true_current[0, loaded].mean() == pytest.approx(1.036 / 0.33, rel=1e-4)
    assert r.true_current[1, loaded].mean() == pytest.approx(I_FRICTION_100, rel=1e-4)
    step_start = 1.2
    rise = [r.time[np.flatnonzero((r.time >= step_start) & (r.true_speed[i] >= 145.0))[0]] - step_start for i in (0, 1)]
    assert rise[0] == pytest.approx(1.92e-3 * 45 / (2.64 - 0.36e-3 * 125), rel=0.1)
    assert rise[1] / rise[0] == pytest.approx(0.5, abs=0.05)
    assert np.abs(r.true_current).max() <= 1.02 * ISERMANN.limits.current


# --- reproducibility and batches -------------------------------------------------------

SHORT = Trajectory().ramp_to(100.0, 687.5).hold(0.1)


def test_the_same_seed_reproduces_a_run_and_another_seed_changes_only_the_noise():
    a, b, c = (DriveSimulator(ISERMANN, SHORT, seed=s).run(200) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.speed, b.speed)
    assert not np.array_equal(a.speed, c.speed)
    np.testing.assert_array_equal(a.true_speed, c.true_speed)


def test_a_batch_equals_its_runs_simulated_alone():
    faults = [[parse_fault("friction:x2@0.1s")], [parse_fault("jam:3Nm@0.15s")], [parse_fault("speed-sensor:stuck@0.2s")]]
    r_true = np.array([1.52, 1.7, 1.4])
    batch = DriveSimulator(
        ISERMANN, SHORT, runs=3, true_motor=replace(M, R=r_true), faults=faults, seed=[11, 12, 13]
    ).run(steps(0.3))
    for i in range(3):
        alone = DriveSimulator(
            ISERMANN, SHORT, true_motor=replace(M, R=r_true[i]), faults=faults[i], seed=[11 + i]
        ).run(steps(0.3))
        for name in ("current", "speed", "position", "voltage", "true_current", "true_speed", "true_position"):
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(alone, name)[0], rtol=1e-12, atol=1e-12)


def test_an_int_seed_gives_run_i_the_ith_spawned_seed_sequence():
    batch = DriveSimulator(ISERMANN, SHORT, runs=2, seed=9).run(50)
    second = DriveSimulator(ISERMANN, SHORT, seed=[np.random.SeedSequence(9).spawn(2)[1]]).run(50)
    np.testing.assert_allclose(batch.speed[1], second.speed[0], rtol=1e-12)


def test_steps_continue_where_run_stopped_and_agree_with_it():
    whole = DriveSimulator(ISERMANN, SHORT, seed=4).run(600)
    sim = DriveSimulator(ISERMANN, SHORT, seed=4)
    first = sim.run(550)  # crosses a noise block
    samples = [sim.step() for _ in range(50)]
    np.testing.assert_array_equal(first.speed[0], whole.speed[0, :550])
    np.testing.assert_array_equal([s.speed[0] for s in samples], whole.speed[0, 550:])
    np.testing.assert_array_equal([s.time for s in samples], whole.time[550:])
    np.testing.assert_array_equal([s.planned_speed for s in samples], whole.planned_speed[550:])


def test_telemetry_times_and_planned_speeds_are_those_of_the_steps():
    r = DriveSimulator(ISERMANN, SHORT, seed=1).run(4)
    np.testing.assert_allclose(r.time, [0.0, T, 2 * T, 3 * T])
    # omega*(k+1) on the 687.5 rad/s^2 ramp: 687.5 * (k + 1) * T
    np.testing.assert_allclose(r.planned_speed, 687.5 * T * np.arange(1, 5))
    assert r.speed.shape == r.true_position.shape == (1, 4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"runs": 0}, "at least 1 run"),
        ({"substeps": 0}, "at least 1 substep"),
        ({"runs": 2, "true_motor": replace(M, R=np.ones(3))}, r"true_motor.R has shape \(3,\); expected a float or \(2,\)"),
        ({"true_motor": replace(M, L=0.0)}, "true_motor.L must be finite and > 0"),
        ({"runs": 2, "seed": [1, 2, 3]}, "one seed per run"),
        ({"runs": 2, "faults": [[], [], []]}, "or 2 such sequences"),
    ],
)
def test_invalid_simulator_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DriveSimulator(ISERMANN, SHORT, **kwargs)
