"""Loading drive profiles: every field validated, errors naming file and key."""

import textwrap

import pytest

from dcdiag_daemon.core.profile import profile_warnings
from dcdiag_daemon.profiles import ProfileError, load_profile, load_profiles
from dcdiag_daemon.units import parse_quantity

from .conftest import DRIVES

GOOD = """\
name: test
node_id: 5
motor: {R: 1.52 ohm, L: 6.82 mH, kE: 0.33, kM: 0.33 Nm/A, J: 1.92e-3, kfr: 0.36e-3}
nominal: {speed: 1500 rpm, voltage: 60 V}
step: 0.5 ms
accuracy: {current: 1 %, speed: 0.01, position: 0.005}
criterion: {gamma: 0.05, omega_min: 8}
limits: {current: 8 A, voltage: 70, speed: 200 rad/s}
"""


def write(tmp_path, text, name="drive.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_example_profiles_load():
    profiles = load_profiles([DRIVES])
    assert [p.name for p in profiles] == ["x-axis", "y-axis", "z-axis"]
    assert [p.node_id for p in profiles] == [1, 2, 3]
    for p in profiles:
        assert p.frames is not None and p.frames.id_offset == p.node_id
        assert profile_warnings(p) == []


def test_units_are_converted_to_si(tmp_path):
    p = load_profile(write(tmp_path, GOOD))
    assert p.motor.L == pytest.approx(6.82e-3)
    assert p.step == pytest.approx(5e-4)
    assert p.nominal_speed == pytest.approx(1500 * 2 * 3.141592653589793 / 60)
    assert p.accuracy.current == pytest.approx(0.01)
    assert p.frames is None


@pytest.mark.parametrize(
    "old, new, key, expected",
    [
        ("L: 6.82 mH", "L: 6.82 V", "motor.L", "is not an inductance"),
        ("R: 1.52 ohm", "R: -1.52", "motor.R", "expected a resistance > 0"),
        ("R: 1.52 ohm", "R: fast", "motor.R", "expected a number and a unit"),
        ("node_id: 5", "node_id: 200", "node_id", "from 1 to 127"),
        ("node_id: 5", "node_id: five", "node_id", "whole number"),
        ("step: 0.5 ms", "step: 5 ms", "step", "below L/R"),
        ("speed: 0.01", "speed: 0.99", "accuracy", "add up to less than 1"),
        ("omega_min: 8", "omega_min: 8, omega_max: 9", "criterion.omega_max", "unknown key"),
        ("gamma: 0.05, ", "", "criterion.gamma", "is required"),
        ("omega_min: 8", "omega_min: 8, speed: filtered", "criterion.speed", "expected one of estimate, reading"),
    ],
)
def test_errors_name_file_key_and_expectation(tmp_path, old, new, key, expected):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert err.value.key == key
    assert str(path) in str(err.value) and expected in str(err.value)


def test_unknown_top_level_key(tmp_path):
    with pytest.raises(ProfileError, match="colour: unknown key"):
        load_profile(write(tmp_path, GOOD + "colour: red\n"))


def test_not_a_mapping_and_bad_yaml(tmp_path):
    with pytest.raises(ProfileError, match="expected a mapping"):
        load_profile(write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(ProfileError, match="not valid YAML"):
        load_profile(write(tmp_path, "name: [unclosed\n"))
    with pytest.raises(ProfileError, match="no such file"):
        load_profiles([tmp_path / "missing.yaml"])


def test_frames_section(tmp_path):
    (tmp_path / "layout.dbc").write_text((DRIVES / "dcdiag.dbc").read_text())
    frames = """\
    frames:
      dbc: layout.dbc
      current: TPDO2.CurrentActual
      speed: TPDO1.VelocityActual
      position: TPDO1.PositionActual
      planned_speed: TPDO2.VelocityDemand
      id_offset: 0x10
    """
    p = load_profile(write(tmp_path, GOOD + textwrap.dedent(frames)))
    assert p.frames.id_offset == 0x10 and p.frames.voltage is None and not p.frames.sync
    assert str(p.frames.speed) == "TPDO1.VelocityActual"
    with pytest.raises(ProfileError, match="frames.speed: expected MESSAGE.SIGNAL"):
        load_profile(write(tmp_path, GOOD + textwrap.dedent(frames).replace("TPDO1.VelocityActual", "Velocity")))
    with pytest.raises(ProfileError, match="frames.dbc: .*No such file or directory"):
        load_profile(write(tmp_path, GOOD + textwrap.dedent(frames).replace("layout.dbc", "nope.dbc")))


@pytest.mark.parametrize("extra, expected", [
    ("tolerance: 3 ms\n  sync: true\n  sync_counter: 16", None),
    ("tolerance: 50 ms", r"frames.tolerance: expected a time below frames.timeout \(50 ms\): a step later than "
                         r"that is silence, not late; got '50 ms'"),
    ("tolerance: -1 ms", r"frames.tolerance: expected a time >= 0"),
    ("sync: true\n  sync_counter: 241", r"frames.sync_counter: expected a whole number from 2 to 240, got 241"),
    ("sync_counter: 16", r"frames.sync_counter: is the SYNC frame's counter: give it with sync: true"),
])
def test_frames_tolerance_and_sync_counter(tmp_path, extra, expected):
    (tmp_path / "layout.dbc").write_text((DRIVES / "dcdiag.dbc").read_text())
    frames = ("frames:\n  dbc: layout.dbc\n  current: TPDO2.CurrentActual\n  speed: TPDO1.VelocityActual\n"
              "  position: TPDO1.PositionActual\n  planned_speed: TPDO2.VelocityDemand\n  " + extra + "\n")
    path = write(tmp_path, GOOD + frames)
    if expected is None:
        p = load_profile(path)
        assert (p.frames.tolerance, p.frames.sync_counter) == (3e-3, 16)
    else:
        with pytest.raises(ProfileError, match=expected):
            load_profile(path)
    if expected is None:
        # absent, they are half a step (StepAssembler's) and CiA 301's largest overflow value
        p = load_profile(write(tmp_path, GOOD + frames.replace("  tolerance: 3 ms\n", "").replace(
            "  sync_counter: 16\n", "")))
        assert (p.frames.tolerance, p.frames.sync_counter) == (None, 240)


def test_duplicate_node_ids_across_files(tmp_path):
    write(tmp_path, GOOD, "a.yaml")
    write(tmp_path, GOOD.replace("name: test", "name: other"), "b.yaml")
    with pytest.raises(ProfileError, match=r"b.yaml: node_id: 5 is already used by .*a.yaml"):
        load_profiles([tmp_path])


def test_euler_warning_above_0_15_l_over_r(tmp_path):
    # L/R = 6.82e-3 / 1.52 = 4.487 ms; 0.15 L/R = 0.673 ms
    ok = load_profile(write(tmp_path, GOOD.replace("step: 0.5 ms", "step: 0.67 ms")))
    assert profile_warnings(ok) == []
    slow = load_profile(write(tmp_path, GOOD.replace("step: 0.5 ms", "step: 0.68 ms")))
    assert "forward Euler" in profile_warnings(slow)[0]


@pytest.mark.parametrize(
    "text, quantity, si",
    [("6.82 mH", "inductance", 6.82e-3), ("60 rpm", "speed", 6.283185307), ("250 us", "time", 2.5e-4),
     ("2 kV", "voltage", 2000.0), ("1.5 %", "ratio", 0.015), (3, "current", 3.0)],
)
def test_parse_quantity(text, quantity, si):
    assert parse_quantity(text, quantity) == pytest.approx(si)


def test_criterion_speed_selects_the_estimate_or_the_reading(tmp_path):
    assert load_profile(write(tmp_path, GOOD)).criterion_speed == "reading"
    p = load_profile(write(tmp_path, GOOD.replace("omega_min: 8", "omega_min: 8, speed: estimate")))
    assert p.criterion_speed == "estimate" and p.judges_estimate  # no frame layout: simulated, U is known
