"""identify: the motor's parameters from a recorded run, against the simulator's true motor."""

import json
import re
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.estimator import Resolution
from dcdiag_daemon.core.identification import IdentificationError, Steps, identify
from dcdiag_daemon.core.profile import Limits, MotorParameters
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import Trajectory, preset, preset_acceleration
from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES

X_AXIS = DRIVES / "x-axis.yaml"
TARGETS = {"R": 0.03, "kE": 0.03, "kM": 0.03, "L": 0.10, "J": 0.10, "kfr": 0.10}  # issue 18


def cli(*args, status=0):
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == status, out.stderr
    return out


def simulated_steps(profile, trajectory, seconds, seed, runs=1):
    sim = DriveSimulator(profile, trajectory, runs=runs, seed=seed)
    tel = sim.run(int(round(seconds / profile.step)))
    return [Steps(tel.time, tel.current[r], tel.speed[r], tel.planned_speed, tel.voltage[r],
                  np.ones(tel.time.size, dtype=bool)) for r in range(runs)]


def cnc(profile, seconds):
    cycle = preset("cnc", profile)
    return cycle.repeat(int(np.ceil(seconds / cycle.duration)) + 1)


# --- the core, on the simulator's telemetry -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["x-axis", "y-axis", "z-axis"])
def test_a_cnc_run_identifies_every_parameter_within_the_targets(name):
    profile = load_profile(DRIVES / f"{name}.yaml")
    true = profile.motor
    inside = {n: 0 for n in TARGETS}
    runs = simulated_steps(profile, cnc(profile, 12.0), 12.0, seed=7, runs=4)
    for steps in runs:
        result = identify(steps, profile)
        for e in result.estimates:
            truth = getattr(true, e.name)
            assert e.identified, e.reason
            assert abs(e.value / truth - 1) <= TARGETS[e.name], e
            inside[e.name] += abs(e.value - truth) <= e.half_width
    # the 95 % intervals of the mechanical parameters hold the truth (docs/identify.md has the 100-run figure)
    assert inside["J"] >= 3 and inside["kfr"] >= 3, inside


def first_order_steps(profile, tau, seconds, fine=200):
    """A drive whose current answers each command step with exp(-t/tau), from a node; its exact U and omega.

    The current command walks a sequence of levels held 40 ms each (speeds of both signs, accelerations
    and cruises); I(t) is known in closed form, omega integrated on a grid of ``fine`` points per step,
    U(k) the mean of R*I + L*dI/dt + kE*omega over [t_k, t_k+1): no quadrature but the fine grid's.
    """
    m, step = profile.motor, profile.step
    n = int(round(seconds / step))
    levels = np.tile([4.0, 0.4, 0.4, -4.0, -4.0, -0.4, -0.4, 4.0, 2.0, 0.8, -2.0, -3.0, 0.2, 2.0], n // 40 // 14 + 1)
    t = np.arange(n * fine + 1) * (step / fine)
    current = np.zeros_like(t)
    for j, (before, after) in enumerate(zip(np.concatenate(([0.0], levels[:-1])), levels)):
        since = t - j * 40 * step
        on = since >= 0.0
        current[on] += (after - before) * (1.0 - np.exp(-since[on] / tau))
    speed = np.zeros_like(t)
    h = step / fine
    for k in range(1, t.size):  # J dw/dt = kM I - kfr w (no load): exact step for I linear over h
        a, b = m.kM / m.J, m.kfr / m.J
        decay = np.exp(-b * h)
        i0, i1 = current[k - 1], current[k]
        speed[k] = speed[k - 1] * decay + a * ((i0 * (1 - decay) / b) + (i1 - i0) * (h - (1 - decay) / b) / (b * h))
    nodes = slice(0, n * fine + 1, fine)
    rest = m.R * current + m.kE * speed  # smooth on the fine grid; L*dI/dt integrates to L*dI exactly
    voltage = np.array([np.trapezoid(rest[k * fine:(k + 1) * fine + 1], dx=h) / step for k in range(n)])
    voltage += m.L * np.diff(current[nodes]) / step
    nodes = slice(0, n * fine, fine)
    return Steps(t[nodes], current[nodes], speed[nodes], speed[nodes], voltage, np.ones(n, dtype=bool))


def test_the_current_integral_s_quadrature_error_is_fitted_not_taken_for_inductance():
    # A current loop faster than T: each command step's response exp(-t/tau) bends within the step, and the
    # trapezoid integrates every step's current short by c*T*dI, c = 1/(1 - r) - tau/T - 1/2, r = exp(-T/tau)
    # (integrate the exponential over a step).  The speed, a*integral of I (a = kM/J), carries the response
    # as -a*tau*dI*exp(-t/tau), whose trapezoid errs by -c*T*a*tau*dI.  In the electrical row that makes
    # R*c*T*dI - kE*c*T*a*tau*dI: alone, the fit would find L + c*T*(R - kE*a*tau).  In the mechanical row
    # it is a*c*T*dI (the kfr/J*integral omega share, 6e-5 of it, left out): the fit's quadrature column is a*c.
    profile = load_profile(X_AXIS)
    m, step, tau = profile.motor, profile.step, 0.3e-3
    r = np.exp(-step / tau)
    c = 1.0 / (1.0 - r) - tau / step - 0.5  # 0.237
    a = m.kM / m.J
    result = identify(first_order_steps(profile, tau, 6.0), profile, Resolution(current=1e-4, speed=1e-4))
    assert result.electrical.theta[1] == pytest.approx(m.L + c * step * (m.R - m.kE * a * tau), rel=1e-4)  # +3.2 %
    assert result.mechanical.theta[3] / a == pytest.approx(c, rel=1e-3)
    found = result.estimate("L")
    assert found.value == pytest.approx(m.L, rel=1e-3)  # L - c*T*kE*a*tau: 7e-4 of L below
    for name in ("R", "kE", "J", "kfr"):
        assert result.estimate(name).value == pytest.approx(getattr(m, name), rel=5e-3), name


def test_a_profile_30_percent_off_does_not_move_what_is_found():
    profile = load_profile(X_AXIS)
    m = profile.motor
    off = replace(profile, motor=replace(m, R=1.3 * m.R, L=0.7 * m.L, kE=1.3 * m.kE, kM=0.7 * m.kM, J=1.3 * m.J,
                                         kfr=0.7 * m.kfr))
    (steps,) = simulated_steps(profile, cnc(profile, 30.0), 30.0, seed=3)  # the targets are for 30 s of cnc
    found = identify(steps, off)
    for e in found.estimates:
        assert abs(e.value / getattr(m, e.name) - 1) <= TARGETS[e.name], e
        assert e.profile_value == getattr(off.motor, e.name)


def test_a_cruise_at_constant_speed_identifies_neither_j_nor_r_apart_from_ke():
    profile = load_profile(X_AXIS)
    w = profile.nominal_speed
    cruise = Trajectory().ramp_to(w, preset_acceleration(profile)).hold(10.0)
    (steps,) = simulated_steps(profile, cruise, 6.0, seed=1)
    after_ramp = steps.time >= 1.0
    steps = Steps(*(getattr(steps, f)[after_ramp] for f in ("time", "current", "speed", "planned_speed",
                                                               "voltage", "continuous")))
    result = identify(steps, profile)
    j = result.estimate("J")
    assert not j.identified and "J needs accelerations" in j.reason
    assert "largest |d omega/dt| in this log is" in j.reason and "ramps of at least" in j.reason
    r = result.estimate("R")
    assert not r.identified and "R and kE cannot be told apart at one constant speed" in r.reason
    assert "J" not in result.identified() and "R" not in result.identified()


def test_a_servo_whose_current_settles_within_a_step_keeps_l_and_says_why_and_kfr_holds_its_rounding():
    # the 100 W servo of bench/identify.py, its friction current at 300 rad/s 2.3e-6 * 300 / 0.06 = 0.0115 A,
    # which the DBC's 0.01 A reads as 0.01 A at every cruise: 13 % off, one error per rounding level
    x = load_profile(X_AXIS)
    motor = MotorParameters(R=2.4, L=3.6e-3, kE=0.06, kM=0.06, J=3e-5, kfr=2.3e-6)
    servo = replace(x, name="servo", motor=motor, nominal_speed=300.0, nominal_voltage=48.0,
                    limits=Limits(current=10.0, voltage=48.0, speed=400.0))
    (steps,) = simulated_steps(servo, cnc(servo, 12.0), 12.0, seed=3)
    steps = replace(steps, current=np.round(steps.current / 0.01) * 0.01, speed=np.round(steps.speed / 1e-4) * 1e-4,
                    voltage=np.round(steps.voltage / 0.01) * 0.01)
    result = identify(steps, servo, Resolution(current=0.01, speed=1e-4, voltage=0.01))
    kfr = result.estimate("kfr")
    assert abs(kfr.value - motor.kfr) <= kfr.half_width, kfr
    l = result.estimate("L")
    assert abs(l.value / motor.L - 1) <= TARGETS["L"] and abs(l.value - motor.L) <= l.half_width, l
    # its interval wider than a quarter of L's band (+-2.5 %): not written, and the reason is the quadrature
    # term, at L/R = 3.6 mH / 2.4 ohm = 1.5 ms, 1.5 steps of 1 ms (as identified: within the interval)
    assert not l.identified and "L" not in result.identified()
    assert "quadrature term's" in l.reason and "at a step T well below L/R" in l.reason, l
    tau = float(re.search(r"L/R is ([0-9.]+) ms", l.reason).group(1))
    assert abs(tau / 1.5 - 1) <= TARGETS["L"], l.reason


def test_a_load_that_steps_while_the_command_is_held_leaves_j_and_kfr_unidentified():
    # the "cruise" preset: six load levels within one held stretch, which gets one load.  The mechanical
    # equation cannot fit that (before this verdict, kfr came out 4 times the truth inside an interval of
    # +-37 %, and was written); the electrical one, which has no load, still gives R and kE
    profile = load_profile(DRIVES / "z-axis.yaml")
    trajectory = preset("cruise", profile)
    (steps,) = simulated_steps(profile, trajectory, trajectory.duration, seed=5)
    result = identify(steps, profile)
    assert result.mechanical.normalised_rms > 3.0
    for name in ("J", "kfr"):
        e = result.estimate(name)
        assert not e.identified and "the mechanical equation does not fit this log" in e.reason, e
        assert name not in result.identified()
    for name in ("R", "kE"):
        assert result.estimate(name).identified
        assert abs(result.estimate(name).value / getattr(profile.motor, name) - 1) <= TARGETS[name]


def test_without_voltage_the_electrical_parameters_and_those_that_need_km_are_not_identified():
    profile = load_profile(X_AXIS)
    (steps,) = simulated_steps(profile, cnc(profile, 6.0), 6.0, seed=2)
    steps = replace(steps, voltage=np.full(len(steps), np.nan))
    result = identify(steps, profile)
    for name in ("R", "L", "kE", "kM", "J", "kfr"):
        e = result.estimate(name)
        assert not e.identified and "armature voltage" in e.reason, e
    assert result.identified() == {}


def test_bad_logs_are_refused_with_the_reason():
    profile = load_profile(X_AXIS)
    (steps,) = simulated_steps(profile, cnc(profile, 4.0), 4.0, seed=2)
    with pytest.raises(IdentificationError, match="too short: 0.499 s"):
        identify(Steps(*(getattr(steps, f)[:500] for f in ("time", "current", "speed", "planned_speed",
                                                              "voltage", "continuous"))), profile)
    still = replace(steps, speed=np.zeros(len(steps)), planned_speed=np.zeros(len(steps)))
    with pytest.raises(IdentificationError, match="never moved"):
        identify(still, profile)
    broken = steps.speed.copy()
    broken[100] = np.nan
    with pytest.raises(IdentificationError, match="not finite"):
        identify(replace(steps, speed=broken), profile)
    with pytest.raises(IdentificationError, match="no complete step"):
        identify(Steps(*(np.array([]),) * 6), profile)


# --- the command, on logs that `simulate` writes --------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("identify")
    shutil.copy(X_AXIS, folder / "x-axis.yaml")
    shutil.copy(DRIVES / "dcdiag.dbc", folder / "dcdiag.dbc")
    made = {}
    for name, extra in (("cnc.log", []), ("cnc.blf", []), ("jam.log", ["--fault", "jam:5Nm@3s-5s"]),
                        ("short.log", [])):
        duration = "0.5" if name == "short.log" else "9"
        cli("simulate", str(folder / "x-axis.yaml"), "--duration", duration, "--seed", "4", "--output",
            str(folder / name), *extra)
        made[name] = str(folder / name)
    return folder, made


@pytest.mark.parametrize("log", ["cnc.log", "cnc.blf"])
def test_identify_prints_every_parameter_and_writes_a_report(logs, log, tmp_path):
    folder, made = logs
    report = tmp_path / "r.json"
    out = cli("identify", made[log], "--profile", str(folder / "x-axis.yaml"), "--report", str(report)).stdout
    for name in ("R (ohm)", "L (mH)", "kE", "kM", "J", "kfr"):
        assert name in out
    data = json.loads(report.read_text())
    true = load_profile(X_AXIS).motor
    for name, limit in TARGETS.items():
        p = data["parameters"][name]
        assert p["identified"] and abs(p["value"] / getattr(true, name) - 1) <= limit, (name, p)
    assert "residual rms" in out and "allow" in out


def test_write_puts_the_identified_values_into_the_motor_section_and_nothing_else(logs, tmp_path):
    folder, made = logs
    profile = tmp_path / "x-axis.yaml"
    shutil.copy(folder / "dcdiag.dbc", tmp_path / "dcdiag.dbc")
    text = (folder / "x-axis.yaml").read_text()
    off = text.replace("R: 0.9 ohm", "R: 1.2 ohm").replace("J: 1.5e-3 kg*m^2", "J: 2.1e-3 kg*m^2")
    profile.write_text(off)
    out = cli("identify", made["cnc.log"], "--profile", str(profile), "--write").stdout
    assert f"into {profile}" in out
    after = profile.read_text()
    assert "# Identified by `dcdiag-daemon identify`" in after
    # outside the motor section, byte for byte; the inline comment on J kept
    assert after.split("nominal:")[1] == off.split("nominal:")[1]
    assert after.split("motor:")[0] == off.split("motor:")[0]
    assert "# rotor plus reduced screw and table" in after
    written = load_profile(profile).motor
    assert abs(written.R / 0.9 - 1) < 0.03 and abs(written.J / 1.5e-3 - 1) < 0.1
    # a second run replaces its own comment
    cli("identify", made["cnc.log"], "--profile", str(profile), "--write")
    assert profile.read_text().count("# Identified by") == 1
    assert cli("check", str(profile)).returncode == 0


@pytest.mark.parametrize("log, args, message", [
    ("jam.log", [], "a jam or a stall in the log"),
    ("short.log", [], "too short"),
    ("cnc.log", ["--node", "5"], "none of x-axis's frames (ids 0x185, 0x285)"),
])
def test_bad_logs_end_with_one_line_and_65(logs, log, args, message):
    folder, made = logs
    out = cli("identify", made[log], "--profile", str(folder / "x-axis.yaml"), *args, status=65)
    assert message in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_a_missing_log_and_a_damaged_one(logs, tmp_path):
    folder, _ = logs
    out = cli("identify", str(tmp_path / "none.log"), "--profile", str(folder / "x-axis.yaml"), status=64)
    assert "no such file" in out.stderr
    bad = tmp_path / "bad.log"
    bad.write_text("not a frame\n")
    out = cli("identify", str(bad), "--profile", str(folder / "x-axis.yaml"), status=65)
    assert "not a candump frame" in out.stderr and "Traceback" not in out.stderr


def test_plot_draws_a_png(logs, tmp_path):
    folder, made = logs
    png = tmp_path / "p.png"
    cli("identify", made["cnc.log"], "--profile", str(folder / "x-axis.yaml"), "--plot", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
