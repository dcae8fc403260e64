"""The detectors beside eq. 19: the measuring system's consistency and the technical limits."""

import math

import pytest

from dcdiag_daemon.core.detectors import default_detectors
from dcdiag_daemon.core.detectors.consistency import BLOCKS, ConsistencyDetector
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


SHORT = 3 * BLOCKS[0]  # readings in the short window


def test_consistent_channels_pass_once_the_short_window_is_full():
    out = judge_all(ConsistencyDetector(make_profile()), samples(100.0, 100.0, SHORT + 5))
    assert all(j.reason == "filling" for j in out[:SHORT - 1])
    assert all(j.passed and j.value == 0.0 for j in out[SHORT - 1:])


def test_a_speed_reading_10_percent_high_fails_by_hand():
    # Isermann's motor, h = 1 % each, T = 1 ms; the speed reads 110 rad/s, the angle advances at 100.
    # The short window: readings k = 0..98, thirds of B = 33.  phi - Phi = 0.1 k - 0.11 k = -0.01 k:
    #   D = -0.01 (82 - 16) = -0.66 rad (the thirds' mean k are 16 and 82); A = 0.11 * 66 = 7.26 rad
    #   beyond the gain band: 0.66 - (0.01 + 0.01) * 7.26 = 0.5148 rad
    #   sigma^2 = (0.01/3)^2 (sum_0^32 (0.1 k)^2 + sum_66^98 (0.1 k)^2) / 33^2 = (114.40 + 2248.84) / 1089 / 9e4
    #                                                            = 2.41122e-5   (the thirds' angle readings)
    #           + (1e-3 * 0.01/3)^2 * 99 * 110^2                    = 1.33100e-5   (the speed readings)
    #           + (kM I_max / J * T^2 / 2)^2 = (1375e-6 / 2)^2       = 4.72656e-7   (the trapezoid rule)
    #   z = 0.5148 / sqrt(3.78949e-5) = 83.63
    out = judge_all(ConsistencyDetector(make_profile()), samples(110.0, 100.0, SHORT))
    assert out[-1].passed is False
    assert out[-1].value == pytest.approx(83.63, abs=0.01)


def test_a_mismatch_within_the_channels_gain_band_passes():
    # the speed reads 1.9 % high, within h_speed + h_position = 2 %: a serviceable measuring system
    out = judge_all(ConsistencyDetector(make_profile()), samples(101.9, 100.0, 3 * BLOCKS[-1] + 10))
    assert all(j.passed and j.value == 0.0 for j in out[SHORT - 1:])


def test_a_window_at_rest_is_not_judged():
    out = judge_all(ConsistencyDetector(make_profile(omega_min=8.0)), samples(0.0, 0.0, SHORT + 10))
    assert [j.reason for j in out[SHORT - 1:]] == ["standstill"] * 11


def test_an_angle_that_jumps_faster_than_the_drive_can_turn_restarts_the_window():
    detector = ConsistencyDetector(make_profile())
    judge_all(detector, samples(100.0, 100.0, SHORT))
    # the int32 position wraps: -214748 rad instead of +214748
    wrapped = Sample(0.2, 1.0, 100.0, -214748.0, 100.0, math.nan)
    assert detector.judge(wrapped).reason == "filling"


def test_a_drive_stopped_dead_is_consistent():
    # 100 rad/s, then 0 at once with the angle held: the trapezoid rule puts 1e-3 * (100 + 0) / 2 = 0.05 rad
    # into the integral that the angle never turned.  The jump, 100 rad/s in a step, is beyond what the
    # drive can do (1375 rad/s^2 * 1 ms = 1.375 rad/s) and the readings' noise (6 * 0.01/3 * 100 = 2 rad/s):
    # the rule is allowed T/2 of the excess, 0.5e-3 * 96.625 = 0.0483 rad, and the windows pass
    detector = ConsistencyDetector(make_profile())
    out = judge_all(detector, samples(100.0, 100.0, 2 * SHORT))
    stopped = [Sample((2 * SHORT + k) * T, 1.0, 0.0, 100.0 * (2 * SHORT - 1) * T, 100.0, math.nan)
               for k in range(SHORT)]
    out += judge_all(detector, stopped)
    assert all(j.passed for j in out[SHORT - 1:] if j.passed is not None)


def test_a_pass_on_a_frozen_reading_is_evidence_of_nothing():
    # a speed reading that has not changed over the short window agrees with a drive holding its speed
    # whether it is live or stuck: condition 0 (core.decision); one that moves names its speed band
    detector = ConsistencyDetector(make_profile())
    frozen = judge_all(detector, samples(100.0, 100.0, SHORT))[-1]
    assert frozen.passed and frozen.condition == 0
    live = [Sample(k * T, 1.0, 100.0 + (0.1 if k % 2 else -0.1), 100.0 * k * T, 100.0, math.nan) for k in range(SHORT)]
    judgement = judge_all(ConsistencyDetector(make_profile()), live)[-1]
    assert judgement.passed and judgement.condition == 1 << 2  # 100 rad/s: the third quarter of the nominal 150


def test_a_cause_kinds_pass_is_evidence_only_where_the_isolation_names_no_cause():
    from dcdiag_daemon.core.detectors.parameters import PositionSensorDetector, SpeedSensorDetector
    from dcdiag_daemon.core.diagnosis import DriveDiagnosis

    profile = make_profile()
    isolation = DriveDiagnosis(profile, 0.0).isolation
    speed, angle = SpeedSensorDetector(isolation), PositionSensorDetector(isolation)
    steady_cruise = Sample(0.0, 1.0, 100.0, 0.0, 100.0, 30.0)  # 100 rad/s: steady, the octave from 75 (bit 0)
    for _ in range(2):  # the step before and this one, with the measuring-system symptom: evidence
        isolation.update(steady_cruise, True)
    isolation.fresh, isolation.named, isolation.size = True, FaultKind.SPEED_SENSOR, 0.05
    j_speed, j_angle = speed.judge(steady_cruise), angle.judge(steady_cruise)
    assert not j_speed.passed and j_speed.condition == 1 << 0
    # the speed reading named: the estimates moved, no evidence that the angle is well, nor that it is not
    assert j_angle.passed and j_angle.condition == 0
    isolation.named = None  # the estimates back at the drive's level: evidence for every cause kind
    assert angle.judge(steady_cruise).condition == 1 << 0
    isolation.fresh = False
    assert speed.judge(steady_cruise).passed is None
