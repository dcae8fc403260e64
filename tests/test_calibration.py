"""Choosing gamma by simulation (core.calibration and the modules it uses, commands.calibrate).

Expected values come from hand computation or from an independent brute
force, never from the module's own output.
"""

import argparse
import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcdiag_daemon.commands import calibrate as command
from dcdiag_daemon.core import calibration as cal
from dcdiag_daemon.core import calibration_runs
from dcdiag_daemon.core import gamma_placement as placing
from dcdiag_daemon.core import judging
from dcdiag_daemon.core.calibration_runs import RunSpec
from dcdiag_daemon.core.fault_cases import FaultCase
from dcdiag_daemon.core.criterion import Criterion
from dcdiag_daemon.core.decision import ANY_CONDITION, Debouncer, FaultKind, Judgement, PlanConditions, Transition
from dcdiag_daemon.core.detectors.identifiability import eq19_conditions
from dcdiag_daemon.core.diagnosis import DriveDiagnosis
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.core.profile import DecisionSettings, Tolerances
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.parallel import process_pool
from dcdiag_daemon.profiles import ProfileError, load_profile

from .conftest import DRIVES, ISERMANN, make_profile

INF = math.inf

# ---------------------------------------------------------------------------
# c_run: the least gamma at which m-of-n debounce raises


def test_window_threshold_by_hand():
    # window 3, raise_count 2; the 2nd smallest of each window, partial windows at the start:
    # [0.9] -> none, [0.9 0.5] -> 0.9, [0.9 0.5 0.8] -> 0.8, [0.5 0.8 0.7] -> 0.7,
    # [0.8 0.7 0.2] -> 0.7, [0.7 0.2 0.9] -> 0.7, [0.2 0.9 0.6] -> 0.6: c = 0.6
    assert judging.window_threshold([0.9, 0.5, 0.8, 0.7, 0.2, 0.9, 0.6], 3, 2) == 0.6
    # the same rule with raise_count 1 is the plain minimum
    assert judging.window_threshold([0.9, 0.5, 0.8, 0.7, 0.2, 0.9, 0.6], 3, 1) == 0.2
    # two low values 4 apart never share a window of 3
    assert judging.window_threshold([0.1, 0.9, 0.9, 0.9, 0.1, 0.9], 3, 2) == 0.9
    # stalled steps (-inf): two in one window raise at any gamma
    assert judging.window_threshold([0.8, -INF, 0.9, -INF, 0.7], 3, 2) == -INF
    # fewer judged values than raise_count: never raises
    assert judging.window_threshold([0.1], 3, 2) == INF


def test_window_threshold_counts_only_windows_that_end_after_first():
    v = [0.1, 0.1, 0.9, 0.9, 0.9, 0.5, 0.9, 0.4]
    assert judging.window_threshold(v, 3, 2) == 0.1
    # windows ending at 3..7: [.1 .9 .9] .9, [.9 .9 .9] .9, [.9 .9 .5] .9, [.9 .5 .9] .9, [.5 .9 .4] .5
    assert judging.window_threshold(v, 3, 2, first=3) == 0.5
    assert judging.window_threshold(v, 3, 2, first=8) == INF


def _debouncer_raises(values, gamma, s: DecisionSettings) -> bool:
    d = Debouncer(s)
    return any(d.update(Judgement(v > gamma, v)) is Transition.RAISE for v in values)


values_st = st.lists(st.sampled_from([-INF, -0.5, 0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.9]), min_size=0, max_size=60)
settings_st = st.integers(1, 8).flatmap(
    lambda w: st.tuples(st.just(w), st.integers(1, w), st.integers(1, 12)).map(lambda t: DecisionSettings(*t)))


@settings(max_examples=300, deadline=None)
@given(values_st, settings_st)
def test_the_live_debouncer_raises_exactly_when_gamma_reaches_c_run(values, s):
    c = judging.window_threshold(values, s.window, s.raise_count)
    for gamma in (-INF, -0.5, 0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.9, 1.0):
        assert _debouncer_raises(values, gamma, s) == (gamma >= c), (gamma, c)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.booleans(), max_size=80), settings_st)
def test_debounce_transitions_are_the_debouncers(failed, s):
    d = Debouncer(s)
    live_raise, live_clear = [], []
    for i, f in enumerate(failed):
        t = d.update(Judgement(not f, 0.0))
        if t is Transition.RAISE:
            live_raise.append(i)
        elif t is Transition.CLEAR:
            live_clear.append(i)
    raised, cleared = judging.debounce(np.array(failed, dtype=bool), s)
    assert raised.tolist() == live_raise and cleared.tolist() == live_clear


conditions_st = st.sampled_from([0, 1, 2, 4, 3, ANY_CONDITION])


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.booleans(), conditions_st), max_size=120), settings_st)
def test_debounce_with_conditions_is_the_debouncer(steps, s):
    d = Debouncer(s)
    live_raise, live_clear = [], []
    for i, (f, condition) in enumerate(steps):
        t = d.update(Judgement(not f, 0.0, "", condition))
        if t is Transition.RAISE:
            live_raise.append(i)
        elif t is Transition.CLEAR:
            live_clear.append(i)
    failed = np.array([f for f, _ in steps], dtype=bool)
    raised, cleared = judging.debounce(failed, s, np.array([c for _, c in steps], dtype=np.int64))
    assert raised.tolist() == live_raise and cleared.tolist() == live_clear


def test_plan_conditions_of_a_run_are_the_detectors():
    profile = make_profile()
    live = PlanConditions(profile)
    planned = calibration_runs.run_trajectory(profile, 2.0).planned_speed(2000, profile.step)
    expected = [live.of(planned[max(k - 1, 0)], planned[k]) for k in range(planned.size)]
    assert judging.plan_conditions(live, planned).tolist() == expected
    # the cnc cycle's first 2 s: dwell, ramp to 150 rad/s, cruise, ramp to the feed at 30, feed, ramp to 0,
    # dwell: speeding up and slowing down through all six bands (octaves from 75 rad/s down to
    # omega_min = 8, and at rest), steady at 150 (band 0), 30 (band 2) and at rest (band 5): 15 conditions
    assert set(expected) == {1 << b for b in range(6, 18)} | {1 << 0, 1 << 2, 1 << 5}


def test_debounce_by_hand_with_a_clear_shorter_than_the_window():
    # window 4, 2 of 4 raise, 1 pass clears: F F P -> raise at 1, clear at 2; the clear forgives
    # the two failures still in the window, so the passes after it raise nothing (issue 14 item 4)
    raised, cleared = judging.debounce(np.array([1, 1, 0, 0, 0, 0], dtype=bool), DecisionSettings(4, 2, 1))
    assert raised.tolist() == [1] and cleared.tolist() == [2]
    # window 5, 2 of 5, 1 pass clears: F F P F P F -> raise at 1, clear at 2; the failures
    # at 3 and 5 are the two after the clear (both within 5 steps): raise again at 5
    raised, cleared = judging.debounce(np.array([1, 1, 0, 1, 0, 1], dtype=bool), DecisionSettings(5, 2, 1))
    assert raised.tolist() == [1, 5] and cleared.tolist() == [2]


# ---------------------------------------------------------------------------
# Placing gamma


def test_choose_gamma_by_hand():
    # the least c_run 0.5, less 10 % of it
    assert placing.choose_gamma([0.6, 0.5, 0.8], margin=0.1) == (0.45, 0.5)
    # a negative bound moves further down: -0.2 - 0.5 * 0.2
    assert placing.choose_gamma([-0.2, 0.3], margin=0.5) == (-0.3, -0.2)
    # one run in three may raise: the midpoint between the smallest and the second smallest
    assert placing.choose_gamma([0.6, 0.5, 0.8], false_alarm_rate=0.34) == (0.55, 0.6)
    with pytest.raises(placing.CalibrationError, match="raise at any gamma"):
        placing.choose_gamma([0.6, -INF])


def test_round_down_never_rounds_up():
    assert placing.round_down(0.45678) == 0.456
    assert placing.round_down(-0.1234) == -0.124
    assert placing.round_down(0.5) == 0.5
    assert placing.round_down(1234.5) == 1230.0


def test_effective_ratio_inverts_the_eq19_value():
    c = Criterion.from_profile(make_profile())
    # at omega* = omega^ the nominal Isermann drive gives det A~ of the hand computation below
    assert placing.effective_ratio(c, _cruise_value(c.det_c)) == pytest.approx(1.0, abs=1e-12)
    assert placing.effective_ratio(c, -INF) == INF


def _cruise_value(det_c: float) -> float:
    # Isermann, T = 1 ms: det A~ = (1 - T R/L)(1 - T kfr/J) + T^2 kE kM/(L J) at omega*/omega^ = 1
    t, m = 1e-3, ISERMANN
    det = (1 - t * 1.52 / 6.82e-3) * (1 - t * 0.36e-3 / 1.92e-3) + t * t * 0.33 * 0.33 / (6.82e-3 * 1.92e-3)
    assert m.R == 1.52 and m.L == 6.82e-3
    return det**3 * det_c  # 0.7853...^3


# ---------------------------------------------------------------------------
# Serviceable space


def test_tolerance_draws_stay_in_their_bands():
    t = Tolerances()
    rng = np.random.default_rng(3)
    draws = [calibration_runs.draw_motor(t, ISERMANN, rng) for _ in range(2000)]
    r = np.array([d.R for d in draws]) / ISERMANN.R
    # 0.925 cold .. 1.075 * (1 + 0.00393 * 40) = 1.244 warm
    assert r.min() >= 0.925 and r.max() <= 1.075 * 1.1572 and r.max() > 1.2
    k = np.array([d.kE / ISERMANN.kE for d in draws])
    assert np.array_equal(k, np.array([d.kM / ISERMANN.kM for d in draws]))  # one draw for both
    assert k.min() >= 0.9 and k.max() <= 1.1
    kfr = np.array([d.kfr for d in draws]) / ISERMANN.kfr
    assert kfr.min() >= 0.5 and kfr.max() <= 2.0
    # log-uniform: half the draws below x1
    assert 0.45 < np.mean(kfr < 1.0) < 0.55


def _profile_with(tmp_path, calibration: str):
    for name in ("x-axis.yaml", "dcdiag.dbc"):
        shutil.copy(DRIVES / name, tmp_path / name)
    path = tmp_path / "x-axis.yaml"
    path.write_text(path.read_text() + calibration)
    return path


def test_tolerances_are_read_with_the_profile(tmp_path):
    t = load_profile(_profile_with(tmp_path, "calibration:\n  J: [0.5, 1.5]\n  warm_up: 60\n")).tolerances
    assert (t.J, t.warm_up, t.L, t.kfr) == ((0.5, 1.5), 60.0, (0.95, 1.05), (0.5, 2.0))
    assert load_profile(DRIVES / "x-axis.yaml").tolerances == Tolerances()
    for text, message in [("  Jay: [1, 2]\n", "calibration.Jay: unknown key"),
                          ("  kfr: 2\n", r"calibration.kfr: expected \[low, high\] finite factors, got 2"),
                          ("  R: [1.2, 1.1]\n", "calibration: tolerance band R must be 0 < low <= high")]:
        with pytest.raises(ProfileError, match=message):
            load_profile(_profile_with(tmp_path, "calibration:\n" + text))


# ---------------------------------------------------------------------------
# Judged exactly as the live daemon judges


def _live_events(profile, telemetry, run):
    """(raise times, clear times) of the eq. 19 detector, one Sample at a time through DriveDiagnosis."""
    diagnosis = DriveDiagnosis(profile, start_time=0.0)
    raises, clears = [], []
    for k in range(telemetry.time.size):
        sample = Sample(float(telemetry.time[k]), float(telemetry.current[run, k]), float(telemetry.speed[run, k]),
                        float(telemetry.position[run, k]), float(telemetry.planned_speed[k]),
                        float(telemetry.voltage[run, k]))
        for e in diagnosis.observe(sample):
            if e.kind is FaultKind.UNIDENTIFIABLE:
                (raises if e.transition is Transition.RAISE else clears).append(e.time)
    return raises, clears


def test_vectorised_judging_raises_when_the_live_daemon_raises():
    profile = make_profile(gamma=0.3, decision=DecisionSettings(window=20, raise_count=10, clear_count=30))
    trajectory = calibration_runs.run_trajectory(profile, 3.0)
    faults = [(), (parse_fault("jam:3Nm@0.3s-0.6s"),), (parse_fault("speed-sensor:dropout@0.25s-0.3s"),
                                                          parse_fault("speed-sensor:dropout@1.2s-1.5s")),
              (parse_fault("speed-sensor:gain:x0.8@1s"),)]
    sim = DriveSimulator(profile, trajectory, runs=4, faults=faults, seed=11)
    telemetry = sim.run(2000)
    criterion = Criterion.from_profile(profile)
    n_raises = n_clears = 0
    for run in range(4):
        live = _live_events(profile, telemetry, run)
        raised, cleared = judging.raise_times(criterion, profile.decision, telemetry.time, telemetry.speed[run],
                                              telemetry.planned_speed, eq19_conditions(profile))
        assert (raised.tolist(), cleared.tolist()) == live
        n_raises, n_clears = n_raises + len(live[0]), n_clears + len(live[1])
    # raises and clears on three runs: the comparison is not vacuous.  A dropout of the speed reading
    # while the plan moves is a stall (-inf), a failure of every condition (core.decision): each of the
    # two raises and clears on the 30 passes (clear_count) of whatever the plan does after it, the
    # first in the ramp it came in, the second in the feed; the jam the same; the gain stays raised.
    assert (n_raises, n_clears) == (4, 3)


def test_a_calibration_batch_times_detection_as_the_live_daemon():
    profile = make_profile(gamma=0.3)
    trajectory = calibration_runs.run_trajectory(profile, 2.5)
    faults = [parse_fault("jam:2.64Nm@0.7s"), parse_fault("speed-sensor:gain:x0.5@0.9s"),
              parse_fault("resistance:x1.3@0.5s"), None]
    seeds = np.random.SeedSequence(5).spawn(len(faults))
    specs = tuple(RunSpec(ISERMANN, None if f is None else i, f, s) for i, (f, s) in enumerate(zip(faults, seeds)))
    results = calibration_runs.simulate_batch(calibration_runs.Batch(profile, trajectory, 2500, specs, 0.3, 0))
    sim = DriveSimulator(profile, trajectory, runs=len(faults), faults=[(f,) if f else () for f in faults],
                         seed=list(seeds))
    telemetry = sim.run(2500)
    detected = 0
    for run, result in enumerate(results):
        raises, _ = _live_events(profile, telemetry, run)
        onset = faults[run].start if faults[run] else 0.0
        assert result.raised_before_onset == any(t < onset for t in raises)
        after = [t for t in raises if t >= onset]
        if faults[run] is None:
            continue
        assert result.detected == bool(after)
        if after:
            detected += 1
            assert result.time_to_detect == pytest.approx(after[0] - onset, abs=1e-12)
    assert detected == 2  # the jam and the speed gain; a higher R is not seen


# ---------------------------------------------------------------------------
# Calibrating


def test_gamma_lands_where_the_hand_computation_puts_it():
    # Noise-free sensors, every serviceable drive the nominal one, and a decision that needs
    # 400 failures in 400 steps: longer than any ramp of the "ramps" preset (0.22 s), shorter
    # than its holds (0.5 s).  A window raises only when all 400 values fail, so c_run is the
    # least over windows of the window's largest value: a window inside a hold, where the drive
    # has settled to omega^ = omega*, gives the cruise value of the nominal model.
    profile = make_profile(h=(0.0, 0.0, 0.0), trajectory="ramps",
                           decision=DecisionSettings(window=400, raise_count=400, clear_count=400))
    exact = Tolerances(R=(1, 1), warm_up=0.0, L=(1, 1), k=(1, 1), J=(1, 1), kfr=(1, 1))
    result = cal.calibrate(replace(profile, tolerances=exact), healthy_runs=2, cases=[], duration=3.0, margin=0.1)
    cruise = _cruise_value(1.0)  # 0.48429...
    assert result.healthy_c == pytest.approx([cruise, cruise], rel=1e-4)
    assert result.gamma == math.floor(cruise * 0.9 * 1000) / 1000  # 0.435...: rounded down to 3 digits
    assert result.false_alarms == 0


CASES = [FaultCase("jam", 2.64), FaultCase("speed-sensor:dropout"), FaultCase("resistance", 1.3)]


@pytest.fixture(scope="module")
def small_calibration():
    profile = make_profile()
    return profile, cal.calibrate(profile, healthy_runs=40, runs_per_case=4, cases=CASES, duration=3.2, seed=7)


def test_calibration_is_reproducible_and_independent_of_the_workers(small_calibration):
    profile, first = small_calibration
    again = cal.calibrate(profile, healthy_runs=40, runs_per_case=4, cases=CASES, duration=3.2, seed=7,
                          run_batches=process_pool(2))
    assert np.array_equal(first.healthy_c, again.healthy_c) and first.gamma == again.gamma
    assert [(r.detected, r.median_time, r.worst_time) for r in first.rows] == \
        [(r.detected, r.median_time, r.worst_time) for r in again.rows]
    other = cal.calibrate(profile, healthy_runs=40, cases=[], duration=3.2, seed=8)
    assert not np.array_equal(first.healthy_c, other.healthy_c)


def test_a_calibrated_profile_is_quiet_on_fresh_runs_and_catches_what_its_table_says(small_calibration):
    profile, result = small_calibration
    assert result.false_alarms == 0 and result.gamma < result.bound == result.healthy_c.min()
    rates = {r.name: r.rate for r in result.rows}
    assert rates["jam:2.64Nm"] == 1.0 and rates["speed-sensor:dropout"] == 1.0  # what the table claims
    calibrated = replace(profile, gamma=result.gamma)
    trajectory = calibration_runs.run_trajectory(profile, 3.2)
    steps = 3200
    fresh = calibration_runs.healthy_specs(profile, 40, seed=1234, tolerances=Tolerances())
    quiet = calibration_runs.simulate_batch(
        calibration_runs.Batch(calibrated, trajectory, steps, tuple(fresh), result.gamma, 0))
    assert not any(r.raised_before_onset for r in quiet)
    caught = [c for c in CASES if rates[FaultCase(c.kind, c.severity).name] == 1.0]
    fresh = calibration_runs.faulty_specs(profile, caught, [4] * len(caught), seed=1234, tolerances=Tolerances(),
                                          duration=3.2)
    runs = calibration_runs.simulate_batch(
        calibration_runs.Batch(calibrated, trajectory, steps, tuple(fresh), result.gamma, 0))
    assert all(r.detected for r in runs)


# ---------------------------------------------------------------------------
# Writing gamma into a profile


PROFILE_TEXT = """\
name: a
criterion:
  # Provisional: the eq. 19 value at omega*/omega^ = 1.6; choose it by simulation
  # with `dcdiag-daemon calibrate`.
  gamma: 0.04             # keep me
  omega_min: 8 rad/s      # below this the drive counts as at rest
limits:
  gamma: 7
"""


def test_rewrite_gamma_edits_the_line_in_place():
    out = command.rewrite_gamma(PROFILE_TEXT, 0.452, ["# Chosen by `dcdiag-daemon calibrate`: test."])
    assert out == PROFILE_TEXT.replace(
        "  # Provisional: the eq. 19 value at omega*/omega^ = 1.6; choose it by simulation\n"
        "  # with `dcdiag-daemon calibrate`.\n  gamma: 0.04 ",
        "  # Chosen by `dcdiag-daemon calibrate`: test.\n  gamma: 0.452")
    # its own comment is replaced again; someone else's is kept
    assert command.rewrite_gamma(out, 0.5, ["# Chosen by `dcdiag-daemon calibrate`: two."]).count("# Chosen") == 1
    mine = PROFILE_TEXT.replace("# Provisional", "# Mine")
    assert "# Mine" in command.rewrite_gamma(mine, 0.5, ["# Chosen by `dcdiag-daemon calibrate`."])
    with pytest.raises(ValueError, match="block-style"):
        command.rewrite_gamma("criterion: {gamma: 0.05, omega_min: 8}\n", 0.5, [])


def _run_command(argv):
    parser = argparse.ArgumentParser()
    command.add_subparser(parser.add_subparsers())
    args = parser.parse_args(["calibrate"] + argv)
    return args.run(args)


def test_the_command_writes_gamma_report_and_plot(tmp_path, capsys):
    for name in ("x-axis.yaml", "dcdiag.dbc"):
        shutil.copy(DRIVES / name, tmp_path / name)
    path = tmp_path / "x-axis.yaml"
    before = path.read_text()
    report, png = tmp_path / "r.json", tmp_path / "c.png"
    assert _run_command([str(path), "--runs", "60", "--duration", "3.1", "--seed", "3", "--write",
                         "--report", str(report), "--plot", str(png), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    data = json.loads(report.read_text())
    gamma = data["gamma"]
    assert load_profile(path).gamma == gamma and f"gamma = {gamma:g}" in out
    # 60 runs: 30 serviceable; 30 over 23 cases = 1 each and the first 7 one more (hand-computed)
    assert data["false_alarms"] == 0 and data["healthy_runs"] == 30 and len(data["faults"]) == 23
    assert [f["runs"] for f in data["faults"]] == [2] * 7 + [1] * 16 and data["runs"] == 60
    # only the gamma line and its comment changed
    changed = [line for line in path.read_text().splitlines() if line not in before.splitlines()]
    assert changed[-1] == f"  gamma: {gamma:g}" and all(line.startswith("  # ") for line in changed[:-1])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("runs, healthy, per_case", [
    (60, 30, [2] * 7 + [1] * 16),       # 30 faulty: 23 x 1 + 7
    (1000, 500, [22] * 17 + [21] * 6),  # 500 faulty: 23 x 21 + 17
    (47, 24, [1] * 23),                 # the odd run is serviceable
    (46, 23, [1] * 23),                 # the fewest for 23 cases
    (9, 9, []),                         # no fault cases: all serviceable
])
def test_split_runs_shares_out_exactly_the_runs_asked(runs, healthy, per_case):
    assert cal.split_runs(runs, len(per_case)) == (healthy, per_case)


def test_split_runs_refuses_too_few_naming_the_minimum():
    with pytest.raises(ValueError, match="45 runs are too few: .* 23 fault cases .* at least 46"):
        cal.split_runs(45, 23)


@pytest.mark.parametrize("runs", [46, 61])
def test_the_command_runs_exactly_the_runs_asked(tmp_path, capsys, runs):
    report = tmp_path / "r.json"
    assert _run_command([str(DRIVES / "x-axis.yaml"), "--runs", str(runs), "--duration", "0.6", "--workers", "1",
                         "--report", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["runs"] == runs and len(data["healthy"]["c_run"]) + len(data["faulty_c_run"]) == runs
    assert f"  {runs} runs x 0.6 s" in capsys.readouterr().out


def test_too_few_runs_is_a_usage_error_naming_the_minimum():
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "calibrate", str(DRIVES / "x-axis.yaml"),
                          "--runs", "45"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 64 and out.stdout == ""
    assert out.stderr == ("error: --runs: 45 runs are too few: one run of each of the 23 fault cases and as many "
                          "serviceable runs need at least 46\n")
