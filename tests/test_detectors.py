"""The detectors beside eq. 19: the measuring system's consistency and the technical limits."""

import math

import pytest

from dcdiag_daemon.core.detectors import default_detectors
from dcdiag_daemon.core.detectors.consistency import WINDOW, ConsistencyDetector
from dcdiag_daemon.core.decision import FaultKind
from dcdiag_daemon.core.sample import Sample

from .conftest import make_profile

T = 1e-3


def samples(speed_reading, true_speed, n, phi0=0.0):
    return [Sample(k * T, 1.0, speed_reading, phi0 + true_speed * k * T, true_speed, math.nan) for k in range(n)]


def judge_all(detector, sequence):
    return [detector.judge(s) for s in sequence]


def test_every_drive_gets_eq19_consistency_and_limits():
    assert [d.kind for d in default_detectors(make_profile())] == [
        FaultKind.UNIDENTIFIABLE, FaultKind.MEASURING_SYSTEM, FaultKind.LIMIT_EXCEEDED]


def test_consistent_channels_pass_once_the_window_is_full():
    out = judge_all(ConsistencyDetector(make_profile()), samples(100.0, 100.0, WINDOW + 5))
    assert all(j.passed is None for j in out[:WINDOW])
    assert all(j.passed and j.value == pytest.approx(0.0, abs=1e-9) for j in out[WINDOW:])


def test_a_speed_reading_10_percent_high_fails_by_hand():
    # Isermann's motor, h = 1 % each, T = 1 ms; the speed reads 110 rad/s, the angle advances at 100:
    #   angle: 10 rad over 100 steps; integrated speed: 100 * 1e-3 * 110 = 11 rad; |diff| = 1 rad
    #   sigma^2 = (0.01/3)^2 (0^2 + 10^2)            = 1.11111e-3   (the two angle readings)
    #           + (1e-3 * 0.01/3)^2 * 101 * 110^2      = 1.35789e-5   (the speed readings)
    #           + (kM I_max / J * T^2 / 2)^2 = (1375 * 1e-6 / 2)^2 = 4.72656e-7  (the trapezoid rule)
    #   z = 1 / sqrt(1.125162e-3) = 29.81
    out = judge_all(ConsistencyDetector(make_profile()), samples(110.0, 100.0, WINDOW + 1))
    assert out[-1].passed is False
    assert out[-1].value == pytest.approx(29.81, abs=0.01)


def test_a_window_at_rest_is_not_judged():
    out = judge_all(ConsistencyDetector(make_profile(omega_min=8.0)), samples(0.0, 0.0, WINDOW + 10))
    assert [j.reason for j in out[WINDOW:]] == ["standstill"] * 10


def test_an_angle_that_jumps_faster_than_the_drive_can_turn_restarts_the_window():
    detector = ConsistencyDetector(make_profile())
    judge_all(detector, samples(100.0, 100.0, WINDOW + 1))
    # the int32 position wraps: -214748 rad instead of +214748
    wrapped = Sample(0.2, 1.0, 100.0, -214748.0, 100.0, math.nan)
    assert detector.judge(wrapped).reason == "filling"
