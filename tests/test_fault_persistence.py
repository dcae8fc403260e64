"""Issue 12 items 5 and 6 on simulated drives: a fault that persists stays raised, one that ends clears,
and the measuring-system check keeps its sensitivity on an axis that keeps turning (|phi| > 1000 rad).

The x axis's own profile (h = 1 %, 1 %, 0.5 %); the project's simulator, whose readings carry the noise
of eq. 8 relative to the reading.  Every expectation is a property of the fault or of the noise model:
a fault raised after its onset, held while it lasts, cleared after it ends; a serviceable drive (its
channel gains at the corners of their bands, its motor at the corners of its tolerance bands) raising
nothing, and its windows' mismatch within the noise the detector assumes (its sigma a bound: the
standardised mismatch has a standard deviation of at most 1).
"""

import math

import numpy as np
import pytest

from dcdiag_daemon.core.decision import Debouncer, Transition
from dcdiag_daemon.core.detectors.consistency import SIGMAS, ConsistencyDetector
from dcdiag_daemon.core.detectors.identifiability import IdentifiabilityDetector
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.profile import MotorParameters
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import Trajectory, preset, preset_acceleration
from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES

X_AXIS = load_profile(DRIVES / "x-axis.yaml")
W = X_AXIS.nominal_speed
STALL = X_AXIS.motor.kM * X_AXIS.limits.current
ONSET = 7.0  # s into the cruise: the axis has turned 150 rad/s * 6.8 s = 1020 rad


def cruise_with_load_steps(profile) -> Trajectory:
    """A spindle or a conveyor: up to nominal speed, 9 s of cruise as the load steps between levels, stop."""
    a = preset_acceleration(profile)
    stall = profile.motor.kM * profile.limits.current
    cruise = Trajectory().dwell(0.1).ramp_to(profile.nominal_speed, a)
    for share in (0.1, 0.3, 0.15, 0.4, 0.05, 0.25):
        cruise = cruise.hold(1.5, load=share * stall)
    return cruise.ramp_to(0.0, a).dwell(0.5)


def serviceable_corners(profile):
    """Channel gains at the corners of their bands (1 +- h), each with a motor at a corner of its bands."""
    h, t, m = profile.accuracy, profile.tolerances, profile.motor
    runs = []
    for i, (speed, position) in enumerate([(1 + h.speed, 1 - h.position), (1 - h.speed, 1 + h.position),
                                           (1 + h.speed, 1 + h.position), (1 - h.speed, 1 - h.position)]):
        corner = 1 if i % 2 else 0
        motor = MotorParameters(R=m.R * t.R[corner], L=m.L * t.L[corner], kE=m.kE * t.k[1 - corner],
                                kM=m.kM * t.k[1 - corner], J=m.J * t.J[corner], kfr=m.kfr * t.kfr[1 - corner])
        runs.append(((parse_fault(f"speed-sensor:gain:x{speed}"), parse_fault(f"position-sensor:gain:x{position}")),
                     motor, speed, position))
    return runs


def judged(profile, telemetry, run, detector):
    """(transitions [(time, RAISE/CLEAR, angle)], judgements) of one detector and its debouncer over a run."""
    debouncer = Debouncer(profile.decision)
    transitions, judgements = [], []
    for k in range(telemetry.time.size):
        sample = Sample(float(telemetry.time[k]), float(telemetry.current[run, k]), float(telemetry.speed[run, k]),
                        float(telemetry.position[run, k]), float(telemetry.planned_speed[k]),
                        float(telemetry.voltage[run, k]))
        judgement = detector.judge(sample)
        judgements.append(judgement)
        transition = debouncer.update(judgement)
        if transition is not None:
            transitions.append((float(telemetry.time[k]), transition, float(telemetry.position[run, k])))
    return transitions, judgements


CRUISE_FAULTS = ["speed-sensor:gain:x1.05", "speed-sensor:gain:x0.95", f"speed-sensor:offset:{0.05 * W}rad/s",
                 "position-sensor:gain:x1.05", "speed-sensor:stuck"]


@pytest.fixture(scope="module")
def cruise():
    """Twelve seconds of the cruise (its second cycle starts at 9.85 s): the nominal drive, four serviceable
    corners, and the faults from ONSET s."""
    corners = serviceable_corners(X_AXIS)
    faults = [()] + [c[0] for c in corners] + [(parse_fault(f"{f}@{ONSET}s"),) for f in CRUISE_FAULTS]
    m = X_AXIS.motor
    motors = [m] + [c[1] for c in corners] + [m] * len(CRUISE_FAULTS)
    true_motor = MotorParameters(**{name: np.array([getattr(x, name) for x in motors])
                                    for name in MotorParameters.__dataclass_fields__})
    trajectory = cruise_with_load_steps(X_AXIS).repeat(2)
    telemetry = DriveSimulator(X_AXIS, trajectory, runs=len(faults), faults=faults, true_motor=true_motor,
                               seed=12).run(12_000)
    return telemetry, corners


@pytest.mark.parametrize("fault", CRUISE_FAULTS)
def test_a_sensor_fault_at_cruise_beyond_1000_rad_is_raised_and_stays_raised(cruise, fault):
    telemetry, corners = cruise
    run = 1 + len(corners) + CRUISE_FAULTS.index(fault)
    transitions, _ = judged(X_AXIS, telemetry, run, ConsistencyDetector(X_AXIS))
    # one raise after the onset, at an angle beyond 1000 rad; no clear in the 5 s after it, through the
    # stop, the dwell and the next cruise (where a stuck reading holds the speed it froze at)
    assert [t for _, t, _ in transitions] == [Transition.RAISE], transitions
    time, _, angle = transitions[0]
    assert ONSET < time and abs(angle) > 1000.0
    if fault != "speed-sensor:stuck":  # a stuck reading shows only once the speed leaves the frozen one
        assert time < ONSET + 1.0


def test_serviceable_measuring_systems_raise_nothing_and_stay_within_the_noise_model(cruise):
    telemetry, corners = cruise
    for run in range(1 + len(corners)):
        detector = ConsistencyDetector(X_AXIS)
        transitions, judgements = judged(X_AXIS, telemetry, run, detector)
        assert transitions == [] and max(j.value for j in judgements if j.passed is not None) <= SIGMAS


def test_the_mismatch_of_a_serviceable_drive_is_the_noise_that_sigma_gives(cruise):
    # eq. 8 with the channels' gains g: the angle less the integrated speed moves by (g_phi/g_omega - 1) A
    # between a window's thirds, plus noise of standard deviation sigma at most (the angle readings' share
    # exact, the speed readings' and the trapezoid rule's bounds).  Standardised over windows that do not
    # overlap (independent noise), short and medium, from |phi| = 0 to 1800 rad, nominal and corners:
    # about 650 values, whose standard deviation is at most 1 to within its sampling error (2.8 %)
    telemetry, corners = cruise
    gains = [(1.0, 1.0)] + [(speed, position) for _, _, speed, position in corners]
    standardised = []
    for run, (speed_gain, position_gain) in enumerate(gains):
        detector = ConsistencyDetector(X_AXIS)
        short, medium = detector._windows[:2]
        for k in range(telemetry.time.size):
            detector.judge(Sample(float(telemetry.time[k]), 0.0, float(telemetry.speed[run, k]),
                                  float(telemetry.position[run, k]), float(telemetry.planned_speed[k]), math.nan))
            for window in (short, medium):
                if (k + 1) % window.span == 0 and window.moving():
                    expected = (position_gain / speed_gain - 1.0) * window.advance()
                    standardised.append((window.mismatch() - expected) / window.sigma())
    assert len(standardised) > 600
    assert np.std(standardised) <= 1.1 and np.max(np.abs(standardised)) < SIGMAS


@pytest.fixture(scope="module")
def cnc():
    """Twelve seconds of cnc (cycles of 3.4 s): an overload the drive can overcome (0.4 of the stall
    torque) from 2 s, the same ending at 6 s, a speed gain from 2 s to 5 s, and a speed reading that
    sticks in the first rapid (0.35 s, at the nominal speed) and one that comes loose at 7 s."""
    faults = [(parse_fault(f"jam:{0.4 * STALL}Nm@2s"),), (parse_fault(f"jam:{0.4 * STALL}Nm@2s-6s"),),
              (parse_fault("speed-sensor:gain:x0.95@2s-5s"),), (parse_fault("speed-sensor:stuck@0.35s"),),
              (parse_fault("speed-sensor:stuck@0.35s-7s"),)]
    trajectory = preset("cnc", X_AXIS).repeat(4)
    return DriveSimulator(X_AXIS, trajectory, runs=len(faults), faults=faults, seed=3).run(12_000)


def test_an_overload_is_raised_once_and_held_across_the_moves(cnc):
    # it shows as the drive lags while it speeds up (eq. 19 fails there) and not at cruise: every cycle
    # speeds up twice, and no cruise between them clears it
    transitions, _ = judged(X_AXIS, cnc, 0, IdentifiabilityDetector(X_AXIS))
    assert [t for _, t, _ in transitions] == [Transition.RAISE] and transitions[0][0] > 2.0


def test_an_overload_that_ends_clears_in_the_moves_after_it_and_raises_no_more(cnc):
    transitions, _ = judged(X_AXIS, cnc, 1, IdentifiabilityDetector(X_AXIS))
    assert [t for _, t, _ in transitions] == [Transition.RAISE, Transition.CLEAR]
    assert 2.0 < transitions[0][0] < 6.0 < transitions[1][0]


def test_a_speed_gain_that_ends_clears(cnc):
    transitions, _ = judged(X_AXIS, cnc, 2, ConsistencyDetector(X_AXIS))
    assert [t for _, t, _ in transitions] == [Transition.RAISE, Transition.CLEAR]
    assert 2.0 < transitions[0][0] < 3.0 and 5.0 < transitions[1][0]


def test_a_stuck_speed_reading_stays_raised_while_stuck_and_clears_once_loose(cnc):
    stuck, _ = judged(X_AXIS, cnc, 3, ConsistencyDetector(X_AXIS))
    assert [t for _, t, _ in stuck] == [Transition.RAISE] and stuck[0][0] > 0.35
    loose, _ = judged(X_AXIS, cnc, 4, ConsistencyDetector(X_AXIS))
    assert [t for _, t, _ in loose] == [Transition.RAISE, Transition.CLEAR] and loose[1][0] > 7.0

