"""Fault specs and the fault schedule of a batch."""

import re

import numpy as np
import pytest

from dcdiag_daemon.core.faults import CATALOGUE, Fault, FaultSchedule, FaultSpecError, parse_fault


@pytest.mark.parametrize(
    "spec, fault",
    [
        ("friction:x3@5s", Fault("friction", 3.0, 5.0)),
        ("jam:2Nm@4s-6s", Fault("jam", 2.0, 4.0, 6.0)),
        ("speed-sensor:stuck@3s", Fault("speed-sensor:stuck", None, 3.0)),
        ("resistance:x1.3@2s", Fault("resistance", 1.3, 2.0)),
        ("current-sensor:offset:0.5A@1s", Fault("current-sensor:offset", 0.5, 1.0)),
        ("speed-sensor:offset:-2.5rad/s@250ms-1.5s", Fault("speed-sensor:offset", -2.5, 0.25, 1.5)),
        ("position-sensor:gain:x0@1e-3s", Fault("position-sensor:gain", 0.0, 0.001)),
        ("lost-load:x0.4", Fault("lost-load", 0.4, 0.0)),
        ("  demagnetisation:x.8@1.5s ", Fault("demagnetisation", 0.8, 1.5)),
    ],
)
def test_specs_parse_to_their_fault(spec, fault):
    assert parse_fault(spec) == fault


def test_sensor_faults_know_their_channel_and_mode():
    fault = parse_fault("position-sensor:dropout@1s")
    assert (fault.channel, fault.mode) == ("position", "dropout")
    assert (parse_fault("jam:1Nm@1s").channel, parse_fault("jam:1Nm@1s").mode) == (None, None)


def test_every_catalogue_kind_has_an_example_that_parses_to_it():
    for kind, description in CATALOGUE.items():
        example = re.search(r"e\.g\. (\S+)$", description).group(1)
        assert parse_fault(example).kind == kind


@pytest.mark.parametrize(
    "fault",
    [
        Fault("friction", 0.1 + 0.2, 1.0 / 3.0, 2.0 / 3.0),
        Fault("jam", 2.0, 4.0, 6.0),
        Fault("speed-sensor:offset", -1e-7, 12.5),
        Fault("current-sensor:dropout", None, 0.0, 1e-3),
    ],
)
def test_describe_round_trips_exactly(fault):
    assert parse_fault(str(fault)) == fault
    assert str(parse_fault(str(fault))) == fault.describe()


def test_describe_writes_the_canonical_spec():
    assert str(parse_fault("jam:2.0Nm@4000ms-6s")) == "jam:2Nm@4s-6s"
    assert str(parse_fault("current-sensor:offset:0.5A@1s")) == "current-sensor:offset:0.5A@1s"


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("frict:x3@5s", "unknown fault 'frict'; expected one of resistance, shorted-turns"),
        ("speed-sensor@1s", "unknown fault 'speed-sensor'"),
        ("friction:3@5s", "severity '3' of friction should be a factor like 'x1.5'"),
        ("friction@5s", "friction needs a severity, a factor like 'x1.5'"),
        ("jam:2N@4s", "severity '2N' of jam should be a torque like '2Nm'"),
        ("current-sensor:offset:0.5rad@1s", "should be an offset like '0.5A'"),
        ("speed-sensor:stuck:x2@3s", "speed-sensor:stuck takes no severity"),
        ("friction:x3@5", "time '5' should be like '5s' or '250ms'"),
        ("friction:x3@5s-", "time '' should be like"),
        ("friction:x3@5s-4s", "end time after its start"),
        ("friction:x0@5s", "positive severity"),
        ("jam:-1Nm@5s", "positive severity"),
        ("speed-sensor:gain:x-1@5s", "factor >= 0"),
        ("friction:x3:x2@5s", "expected friction[:<severity>]@<start>[-<end>]"),
        ("friction:x3@-1s", "start time >= 0 s"),
    ],
)
def test_bad_specs_name_the_spec_and_what_was_expected(spec, expected):
    with pytest.raises(FaultSpecError) as info:
        parse_fault(spec)
    assert repr(spec) in str(info.value)
    assert expected in str(info.value)


def test_faults_are_checked_when_built_directly():
    with pytest.raises(FaultSpecError, match="needs a finite severity"):
        Fault("inertia", None, 1.0)
    with pytest.raises(FaultSpecError, match="unknown fault kind"):
        Fault("overheat", 1.0)


TICK = 1e-3


def schedule(*runs: list[str]) -> FaultSchedule:
    return FaultSchedule([[parse_fault(s) for s in run] for run in runs], TICK)


def test_drive_faults_scale_their_parameters_while_active():
    s = schedule(["friction:x3@1s-2s", "friction:x2@1.5s"], ["shorted-turns:x0.9@1s"], ["resistance:x1.3@0.5s"])
    np.testing.assert_allclose(s.drive_effects(999).factors["kfr"], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(s.drive_effects(1000).factors["kfr"], [3.0, 1.0, 1.0])
    np.testing.assert_allclose(s.drive_effects(1500).factors["kfr"], [6.0, 1.0, 1.0])
    np.testing.assert_allclose(s.drive_effects(2000).factors["kfr"], [2.0, 1.0, 1.0])
    effects = s.drive_effects(1000)
    np.testing.assert_allclose(effects.factors["L"], [1.0, 0.81, 1.0])
    np.testing.assert_allclose(effects.factors["kE"], [1.0, 0.9, 1.0])
    np.testing.assert_allclose(effects.factors["kM"], [1.0, 0.9, 1.0])
    np.testing.assert_allclose(effects.factors["R"], [1.0, 1.0, 1.3])
    assert list(s.events) == [500, 1000, 1500, 2000, np.iinfo(np.int64).max]


def test_jam_adds_torque_and_lost_load_drops_the_load():
    s = schedule(["jam:2Nm@1s-2s", "jam:0.5Nm@1s"], ["lost-load:x0.4@1s"])
    effects = s.drive_effects(1200)
    np.testing.assert_allclose(effects.jam_torque, [2.5, 0.0])
    np.testing.assert_allclose(effects.load_scale, [1.0, 0.0])
    np.testing.assert_allclose(effects.factors["J"], [1.0, 0.4])
    np.testing.assert_allclose(s.drive_effects(2000).jam_torque, [0.5, 0.0])


def test_sensor_faults_change_the_readings_of_their_channel_only():
    s = schedule(
        ["speed-sensor:gain:x1.1@1s", "speed-sensor:offset:2rad/s@1s"],
        ["current-sensor:dropout@1s-2s"],
        ["position-sensor:stuck@1s-3s"],
    )
    for tick, speed, current, position, expected in [
        (999, 10.0, 1.0, 5.0, ([10.0] * 3, [1.0] * 3, [5.0] * 3)),
        (1000, 10.0, 1.0, 5.0, ([13.0, 10.0, 10.0], [1.0, 0.0, 1.0], [5.0] * 3)),
        (1500, 20.0, 2.0, 7.0, ([24.0, 20.0, 20.0], [2.0, 0.0, 2.0], [7.0, 7.0, 5.0])),
        (3000, 20.0, 2.0, 7.0, ([24.0, 20.0, 20.0], [2.0] * 3, [7.0] * 3)),
    ]:
        readings = {"current": np.full(3, current), "speed": np.full(3, speed), "position": np.full(3, position)}
        s.apply_sensor_faults(tick, readings)
        np.testing.assert_allclose(readings["speed"], expected[0])
        np.testing.assert_allclose(readings["current"], expected[1])
        np.testing.assert_allclose(readings["position"], expected[2])


def test_sensor_faults_leave_the_drive_alone():
    effects = schedule(["speed-sensor:gain:x2@0s"]).drive_effects(10)
    assert all(f.tolist() == [1.0] for f in effects.factors.values())
    assert schedule(["speed-sensor:gain:x2@0s"]).events.size == 0
