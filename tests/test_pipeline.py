"""Bad input through the pipeline: counted per drive and kind, never a crash or an alarm."""

import struct
from dataclasses import replace

import cantools
import pytest

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
TPDO1, TPDO2 = DB.get_message_by_name("TPDO1"), DB.get_message_by_name("TPDO2")


def frames(node, speed, planned, current=1.0, position=0.0, voltage=30.0):
    return [
        (0x180 + node, TPDO1.encode({"PositionActual": position, "VelocityActual": speed})),
        (0x280 + node, TPDO2.encode({"CurrentActual": current, "VelocityDemand": planned, "VoltageActual": voltage})),
    ]


def play(pipeline, steps, node=1, t0=0.0, **kw):
    """Steps at 1 ms; the angle advances with the speed reading, as consistent channels do."""
    events = []
    for k in range(steps):
        t = t0 + k * 1e-3
        events += pipeline.on_frame(0x080, b"", t)
        for can_id, data in frames(node, position=kw["speed"] * t, **kw):
            events += pipeline.on_frame(can_id, data, t + 1e-4)
    return events


@pytest.fixture
def pipeline():
    return Pipeline(load_profiles([DRIVES]), start_time=0.0)


def test_healthy_steps_are_judged_and_raise_nothing(pipeline):
    assert play(pipeline, 500, speed=100.0, planned=100.5) == []
    x = pipeline.drives[0].diagnosis
    assert x.steps_judged == 500 and x.active == []


def test_stalled_drive_raises_unidentifiable_after_raise_count_steps(pipeline):
    # default decision: 10 failing steps of the last 20 raise
    events = play(pipeline, 9, speed=0.0, planned=100.0)
    assert events == []
    events = play(pipeline, 1, speed=0.0, planned=100.0, t0=0.009)
    ((drive, event),) = events
    assert drive.profile.name == "x-axis"
    assert (event.kind, event.transition, event.value) == (FaultKind.UNIDENTIFIABLE, Transition.RAISE, float("-inf"))


@pytest.mark.parametrize(
    "can_id, data, remote, kind",
    [
        (0x181, b"\x00" * 7, False, "length"),
        (0x281, b"\x00" * 9, False, "length"),
        (0x181, b"", True, None),
    ],
)
def test_bad_frames_are_counted_and_never_judged(pipeline, can_id, data, remote, kind):
    for k in range(50):
        pipeline.on_frame(0x080, b"", k * 1e-3)
        assert pipeline.on_frame(can_id, data, k * 1e-3 + 1e-4, is_remote=remote) == []
    drive = pipeline.drives[0]
    assert drive.diagnosis.steps_judged == 0
    if remote:
        assert pipeline.counts.remote == 50
    else:
        assert drive.malformed[kind] == 50 and pipeline.counts.malformed == 50


def test_unknown_ids_and_extended_twins_are_counted_as_unknown(pipeline):
    pipeline.on_frame(0x123, b"\x01", 0.0)
    pipeline.on_frame(0x181, struct.pack("<ii", 0, 0), 0.0, is_extended=True)  # 29-bit 0x181 is another frame
    assert pipeline.counts.unknown == 2 and pipeline.counts.malformed == 0


def test_drives_are_judged_independently(pipeline):
    events = []
    motors = {d.profile.node_id: d.profile.motor for d in pipeline.drives}
    for k in range(30):
        t = k * 1e-3
        pipeline.on_frame(0x080, b"", t)
        for node, speed in ((1, 100.0), (2, 0.0), (3, 120.0)):
            m = motors[node]
            voltage = m.R * 1.0 + m.kE * speed  # eq. 2 at a steady 1 A, the angle advancing with the speed:
            planned = 100.0 if node != 3 else 120.0  # readings the state estimator finds consistent
            for can_id, data in frames(node, speed=speed, planned=planned, voltage=voltage, position=speed * t):
                events += pipeline.on_frame(can_id, data, t + 1e-4)
    assert [(d.profile.name, e.kind) for d, e in events] == [("y-axis", FaultKind.UNIDENTIFIABLE)]


def test_silent_drive_gets_no_data_after_its_timeout_and_clears_when_it_talks(pipeline):
    play(pipeline, 10, speed=100.0, planned=100.0)
    # last step at 9 ms; timeout 50 ms (frames.timeout default)
    assert [e for _, e in pipeline.check_silence(0.058)] == []
    silence = pipeline.check_silence(0.060)
    assert [(d.profile.name, e.kind, e.transition) for d, e in silence] == [
        ("x-axis", FaultKind.NO_DATA, Transition.RAISE)]
    # raised when the timeout ran out (9 ms + 50 ms), not at the check (60 ms); the silence seen is its value
    assert (silence[0][1].time, silence[0][1].value) == (pytest.approx(0.059), pytest.approx(0.051))
    events = play(pipeline, 1, speed=100.0, planned=100.0, t0=0.1)
    assert [(e.kind, e.transition) for _, e in events] == [(FaultKind.NO_DATA, Transition.CLEAR)]


def test_never_heard_drives_get_the_startup_grace(pipeline):
    assert pipeline.check_silence(4.9) == []
    assert {d.profile.name for d, _ in pipeline.check_silence(5.1)} == {"x-axis", "y-axis", "z-axis"}


def test_limit_exceeded_raises_its_own_fault(pipeline):
    # x-axis current limit 12 A, current accuracy 1 %: 15 A / (12 A * 1.01) = 1.2376
    events = play(pipeline, 20, speed=100.0, planned=100.0, current=15.0)
    assert [(e.kind, round(e.value, 4)) for _, e in events] == [(FaultKind.LIMIT_EXCEEDED, 1.2376)]


def test_a_reading_at_the_limit_within_its_accuracy_is_no_fault(pipeline):
    # 12.1 A is above the 12 A limit by less than the channel's 1 %
    assert play(pipeline, 40, speed=100.0, planned=100.0, current=12.1) == []


def test_interrupt_breaks_continuity(pipeline):
    play(pipeline, 5, speed=0.0, planned=100.0)  # 5 failures in the window
    pipeline.interrupt()
    # after the gap the window starts afresh: 9 more failures do not raise (10 needed)
    assert play(pipeline, 9, speed=0.0, planned=100.0, t0=1.0) == []


def test_a_remote_sync_is_counted_as_remote(pipeline):
    pipeline.on_frame(0x080, b"", 0.0, is_remote=True)
    assert pipeline.counts.remote == 1 and pipeline.counts.unknown == 0


# -- state carried over a restart or a reload (issue 14 item 2) -------------------------------


def test_a_fault_carried_over_is_active_without_a_raise_and_clears_after_clear_count_good_steps():
    pipeline = Pipeline(load_profiles([DRIVES]), start_time=0.0)
    x = pipeline.drives[0].diagnosis
    assert x.carry_over(FaultKind.UNIDENTIFIABLE) and x.active == [FaultKind.UNIDENTIFIABLE]
    assert x.carried_over == {FaultKind.UNIDENTIFIABLE}
    # x-axis.yaml: decision clear_count 200 (the default); the first judged step ends "carried over"
    assert play(pipeline, 1, speed=100.0, planned=100.5) == [] and x.carried_over == set()
    assert play(pipeline, 198, speed=100.0, planned=100.5, t0=0.001) == []
    ((drive, event),) = play(pipeline, 1, speed=100.0, planned=100.5, t0=0.199)
    assert (drive.profile.name, event.kind, event.transition) == ("x-axis", FaultKind.UNIDENTIFIABLE, Transition.CLEAR)


def test_a_carried_over_fault_that_fails_again_is_confirmed_without_a_second_raise():
    pipeline = Pipeline(load_profiles([DRIVES]), start_time=0.0)
    x = pipeline.drives[0].diagnosis
    x.carry_over(FaultKind.UNIDENTIFIABLE)
    assert play(pipeline, 50, speed=0.0, planned=100.0) == []  # stalled: it fails every step
    assert x.active == [FaultKind.UNIDENTIFIABLE] and x.carried_over == set()


def test_no_data_carried_over_clears_with_the_first_step():
    pipeline = Pipeline(load_profiles([DRIVES]), start_time=0.0)
    assert pipeline.drives[0].diagnosis.carry_over(FaultKind.NO_DATA)
    ((drive, event),) = play(pipeline, 1, speed=100.0, planned=100.5)
    assert (event.kind, event.transition) == (FaultKind.NO_DATA, Transition.CLEAR)


def test_a_reload_keeps_unchanged_drives_carries_over_changed_ones_and_clears_removed_ones():
    profiles = load_profiles([DRIVES])
    old = Pipeline(profiles, start_time=0.0)
    play(old, 10, speed=0.0, planned=100.0)  # x-axis stalls: unidentifiable raised
    old.drives[1].diagnosis.carry_over(FaultKind.NO_DATA)  # y-axis silent
    old.drives[2].diagnosis.carry_over(FaultKind.LIMIT_EXCEEDED)  # z-axis over a limit
    x, y, z = profiles
    new = Pipeline([x, replace(y, gamma=y.gamma / 2)], start_time=1.0, previous=old)
    assert new.drives[0] is old.drives[0]  # unchanged: the same state, no second raise
    assert new.drives[1] is not old.drives[1] and new.drives[1].diagnosis.active == [FaultKind.NO_DATA]
    assert new.drives[1].diagnosis.carried_over == {FaultKind.NO_DATA}
    assert [(d.profile.name, kind) for d, kind in new.to_clear] == [("z-axis", FaultKind.LIMIT_EXCEEDED)]
    assert new.counts is old.counts  # the frames/s after a reload go on from the same count
