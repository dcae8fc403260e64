"""Setpoint trajectories: hand-computed ramps, loads, planned speeds and presets."""

import numpy as np
import pytest

from dcdiag_daemon.core.trajectory import PRESETS, Trajectory, preset, preset_acceleration

from .conftest import make_profile

ISERMANN = make_profile(step=0.5e-3, name="isermann")  # Isermann's motor, as in conftest

# 0 -> 10 rad/s at 100 rad/s^2 (0.1 s), cruise 1 s against 2 N*m, reverse to -10 (0.2 s), cruise 0.5 s
RAMP_HOLD_REVERSE = Trajectory().ramp_to(10.0, 100.0).hold(1.0, load=2.0).ramp_to(-10.0, 100.0).hold(0.5, load=2.0)


def test_ramp_lasts_speed_change_over_acceleration():
    assert RAMP_HOLD_REVERSE.times == pytest.approx((0.0, 0.1, 1.1, 1.3, 1.8))
    assert RAMP_HOLD_REVERSE.duration == pytest.approx(1.8)


def test_speed_is_linear_on_ramps_and_held_after_the_end():
    t = np.array([0.0, 0.05, 0.5, 1.2, 1.3, 1.5, 5.0])
    np.testing.assert_allclose(RAMP_HOLD_REVERSE.speed(t), [0.0, 5.0, 10.0, 0.0, -10.0, -10.0, -10.0], atol=1e-12)


def test_acceleration_is_the_slope_of_the_segment_and_zero_outside():
    t = np.array([-1.0, 0.0, 0.05, 0.5, 1.2, 1.5, 1.8, 5.0])
    np.testing.assert_allclose(RAMP_HOLD_REVERSE.acceleration(t), [0, 100, 100, 0, -100, 0, 0, 0])


def test_load_opposes_the_motion_and_acts_on_holds_only():
    t = np.array([0.05, 0.5, 1.2, 1.5, 5.0])
    np.testing.assert_allclose(RAMP_HOLD_REVERSE.load(t), [0.0, 2.0, 0.0, -2.0, 0.0])


def test_planned_speed_of_step_k_is_the_setpoint_at_the_next_step():
    planned = Trajectory().ramp_to(10.0, 100.0).planned_speed(15, 0.01)
    np.testing.assert_allclose(planned[[0, 4, 9, 14]], [1.0, 5.0, 10.0, 10.0])
    later = Trajectory().ramp_to(10.0, 100.0).planned_speed(2, 0.01, first=4)
    np.testing.assert_allclose(later, [5.0, 6.0])


def test_displacement_is_the_area_under_the_speed():
    # ramp 0.1 s to 10: 0.5 rad; cruise 1 s: 10 rad; ramp 10 -> -10 in 0.2 s: 0 rad; -10 for 0.5 s: -5 rad
    assert RAMP_HOLD_REVERSE.displacement() == pytest.approx(5.5)


def test_builders_return_new_trajectories():
    start = Trajectory()
    start.ramp_to(5.0, 10.0)
    assert start == Trajectory()


def test_repeat_chains_copies_in_time():
    cycle = Trajectory().ramp_to(10.0, 100.0).ramp_to(0.0, 100.0).dwell(0.3)
    twice = cycle.repeat(2)
    assert twice.duration == pytest.approx(1.0)
    np.testing.assert_allclose(twice.speed([0.05, 0.55, 0.75]), [5.0, 5.0, 0.0])


def test_repeat_needs_a_cycle_that_ends_where_it_starts():
    with pytest.raises(ValueError, match="starting speed"):
        Trajectory().ramp_to(10.0, 100.0).repeat(2)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Trajectory().ramp_to(10.0, 0.0), "acceleration"),
        (lambda: Trajectory().hold(0.0), "positive duration"),
        (lambda: Trajectory().hold(1.0, load=1.0), "standstill"),
        (lambda: Trajectory().ramp_to(5.0, 10.0).dwell(1.0), "ramp to 0 first"),
        (lambda: Trajectory(times=(0.0, 0.0), speeds=(0.0, 0.0), loads=(0.0,)), "rise strictly"),
        (lambda: Trajectory(times=(0.0, 1.0), speeds=(0.0, 1.0)), "one load per segment"),
    ],
)
def test_invalid_trajectories_are_refused(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_preset_acceleration_is_half_the_current_limited_one():
    # 0.5 * kM * I_max / J = 0.5 * 0.33 * 8 / 1.92e-3
    assert preset_acceleration(ISERMANN) == pytest.approx(687.5)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_start_and_end_at_rest_within_the_speed_limit(name):
    trajectory = preset(name, ISERMANN)
    assert trajectory.speeds[0] == 0.0 and trajectory.final_speed == 0.0
    assert max(abs(w) for w in trajectory.speeds) == pytest.approx(150.0)
    slopes = np.abs(np.diff(trajectory.speeds) / np.diff(trajectory.times))
    assert slopes.max() == pytest.approx(687.5)


def test_reversal_preset_runs_both_ways():
    speeds = preset("reversal", ISERMANN).speeds
    assert min(speeds) == pytest.approx(-150.0) and max(speeds) == pytest.approx(150.0)


def test_cnc_preset_cuts_at_feed_speed_dwells_and_returns_to_its_start():
    cnc = preset("cnc", ISERMANN)
    loaded = [i for i, m in enumerate(cnc.loads) if m != 0.0]
    assert len(loaded) == 1
    # feed at 0.2 * 150 rad/s against 0.25 * kM * I_max = 0.66 N*m, opposing the motion
    assert cnc.speeds[loaded[0]] == pytest.approx(30.0)
    assert cnc.loads[loaded[0]] == pytest.approx(0.66)
    dwells = [i for i in range(len(cnc.loads)) if cnc.speeds[i] == 0.0 == cnc.speeds[i + 1]]
    assert len(dwells) >= 2
    assert min(cnc.speeds) == pytest.approx(-150.0)
    assert cnc.displacement() == pytest.approx(0.0, abs=1e-9)


def test_cruise_preset_holds_nominal_speed_while_the_load_steps_between_levels():
    cruise = preset("cruise", ISERMANN)
    loaded = [i for i, m in enumerate(cruise.loads) if m != 0.0]
    # stall torque kM * I_max = 0.33 * 8 = 2.64 N*m; the levels 0.1, 0.3, 0.15, 0.4, 0.05, 0.25 of it
    np.testing.assert_allclose([cruise.loads[i] for i in loaded], [0.264, 0.792, 0.396, 1.056, 0.132, 0.66])
    assert loaded == list(range(loaded[0], loaded[0] + 6))  # one unbroken cruise
    for i in loaded:
        assert cruise.speeds[i] == cruise.speeds[i + 1] == pytest.approx(150.0)
        assert cruise.times[i + 1] - cruise.times[i] == pytest.approx(1.5)
    # dwell 0.1 s, ramp 150 / 687.5 s, cruise 9 s, ramp down, dwell 0.5 s
    assert cruise.duration == pytest.approx(0.1 + 2 * 150.0 / 687.5 + 9.0 + 0.5)
    assert cruise.acceleration([5.0]) == pytest.approx([0.0])


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(ValueError, match="'milling'.*ramps, reversal, cnc"):
        preset("milling", ISERMANN)
