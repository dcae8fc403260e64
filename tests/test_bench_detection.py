"""bench/detection.py: its bookkeeping on hand-made event lists, its fault list, and a quick run."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.detection import (CAUSE_LABELS, cases, excited_seconds, false_raises, first_raise, named_cause,
                             while_faulty)
from dcdiag_daemon.codec import SHIPPED_DRIVES
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent
from dcdiag_daemon.profiles import load_profile

REPO = Path(__file__).resolve().parent.parent
T = 1e-3
RAISE, CLEAR = Transition.RAISE, Transition.CLEAR

# a residual raised and cleared before the onset at 4 s; after it eq. 19, then R, then kE = kM
EVENTS = [
    FaultEvent(1.0, FaultKind.RESIDUAL, RAISE, 2.0),
    FaultEvent(1.5, FaultKind.RESIDUAL, CLEAR, 0.5),
    FaultEvent(4.2, FaultKind.UNIDENTIFIABLE, RAISE, 0.1),
    FaultEvent(4.6, FaultKind.RESISTANCE, RAISE, 0.2, "R +20 %"),
    FaultEvent(4.7, FaultKind.FLUX, RAISE, -0.1),
]


def test_detection_is_the_first_raise_of_any_kind_at_or_after_the_onset():
    assert first_raise(EVENTS, 4.0, T).kind is FaultKind.UNIDENTIFIABLE
    assert first_raise(EVENTS, 4.2, T).time == 4.2  # the onset's own step is the first faulty one
    assert first_raise(EVENTS, 4.8, T) is None
    assert first_raise(EVENTS, 0.0, T).time == 1.0


def test_the_named_cause_is_the_first_cause_kind_raised_after_the_onset():
    assert named_cause(EVENTS, 4.0, T) == "resistance"  # eq. 19 came first but names nothing
    assert named_cause(EVENTS, 4.65, T) == "flux"
    assert named_cause(EVENTS[:3], 4.0, T) is None  # detected, no cause named


def test_a_clear_names_nothing_and_detects_nothing():
    events = [FaultEvent(4.1, FaultKind.RESISTANCE, CLEAR, 0.0), FaultEvent(4.3, FaultKind.FLUX, RAISE, 0.1)]
    assert named_cause(events, 4.0, T) == "flux"
    assert first_raise(events, 4.0, T).time == 4.3


def test_false_raises_are_the_raises_before_the_onset():
    assert [(e.time, e.kind) for e in false_raises(EVENTS, 4.0, T)] == [(1.0, FaultKind.RESIDUAL)]
    late = FaultEvent(3.999, FaultKind.RESIDUAL, RAISE, 2.0)  # one step before the onset: still serviceable
    assert false_raises([late], 4.0, T) == [late]
    assert len(false_raises(EVENTS, float("inf"), T)) == 4  # a serviceable run: every raise


def test_raises_and_clears_while_faulty_are_those_at_or_after_the_onset():
    # as an Outcome keeps them: the residual's raise and clear before 4 s are a serviceable drive's; from the
    # onset's own step on, eq. 19 raises, clears and raises again (a flap), and R raises
    events = [(e.time, e.kind.label, e.transition.value, e.cause) for e in EVENTS]
    events += [(4.65, "unidentifiable", "clear", ""), (4.9, "unidentifiable", "raise", "")]
    assert while_faulty(events, 4.2, T) == (4, 1)
    assert while_faulty(events, 1.0, T) == (5, 2)
    assert while_faulty(events, 5.0, T) == (0, 0)


def test_excited_seconds_count_the_learnt_windows_from_the_onset_to_the_raise():
    windows = [3.99, 4.0, 4.01, 4.5, 5.0, 5.01]  # end times of learnt 10 ms windows
    # 4.0, 4.01, 4.5 and 5.0 lie within [4, 5]: 4 windows of 10 ms
    assert excited_seconds(windows, 4.0, 5.0, 0.01, T) == pytest.approx(0.04)
    assert excited_seconds(windows, 4.6, 4.9, 0.01, T) == 0.0  # a dwell: time passes, nothing excites


def test_the_faults_are_the_issues_severities_scaled_to_the_profile():
    x = load_profile(SHIPPED_DRIVES / "x-axis.yaml")  # kM 0.3 N*m/A, I_max 12 A, w_nom 150 rad/s
    by_name = {c.name: c for c in cases(x)}
    assert by_name["overload: jam 0.4 kM*I_max"].fault.severity == pytest.approx(1.44)
    assert by_name["jam 1.5 kM*I_max"].fault.severity == pytest.approx(5.4)
    assert by_name["current-sensor:offset +0.05 I_max"].fault.severity == pytest.approx(0.6)
    assert by_name["speed-sensor:offset +0.05 w_nom"].fault.severity == pytest.approx(7.5)
    assert by_name["resistance:x1.2"].fault.severity == 1.2
    assert by_name["demagnetisation:x0.9"].expected == "flux"
    assert all(c.expected in CAUSE_LABELS.values() for c in cases(x))
    abrupt = {c.name for c in cases(x) if c.abrupt}
    assert abrupt == {"speed-sensor:stuck", "speed-sensor:dropout", "position-sensor:stuck",
                      "position-sensor:dropout", "jam 1.5 kM*I_max"}


def test_cause_labels_are_the_fault_kinds_labels():
    for value, label in CAUSE_LABELS.items():
        if value in {k.value for k in FaultKind}:
            assert FaultKind(value).label == label


def test_a_quick_run_prints_the_tables_and_writes_every_run(tmp_path):
    out = tmp_path / "detection.json"
    done = subprocess.run([sys.executable, "-m", "bench.detection", "--quick", "--faults", "resistance,dropout",
                           "--trajectories", "cnc", "--serviceable-steps", "20000", "--json", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    for heading in ("Targets", "Detection", "Confusion", "Serviceable drives: false alarms", "Parameter estimates"):
        assert f"#### {heading}" in done.stdout
    runs = json.loads(out.read_text())["outcomes"]
    labels = sorted(o["label"] for o in runs)
    # one run of each fault whose name holds 'resistance' or 'dropout', one serviceable run of 20 s
    assert labels == ["position-sensor:dropout", "resistance:x1.2", "serviceable", "speed-sensor:dropout"]
    assert all(o["profile"] == "x-axis" and o["trajectory"] == "cnc" for o in runs)
    again = subprocess.run([sys.executable, "-m", "bench.detection", "--from-json", str(out)], cwd=REPO,
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout == done.stdout  # the tables from the file, not simulated again
