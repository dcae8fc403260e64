"""Assembling a drive's frames into steps: separate, late, twice or not at all."""

import math

from dcdiag_daemon.core.assembly import StepAssembler

ROLES = ("current", "speed", "position", "planned_speed")
T = 1e-3


def values(**kw):
    base = dict(current=1.0, speed=100.0, position=2.0, planned_speed=101.0)
    base.update(kw)
    return base


def feed(a, t, **kw):
    out = None
    for role, v in values(**kw).items():
        out = a.on_value(role, v, t) or out
    return out


def test_sync_step_is_emitted_by_the_frame_that_completes_it():
    a = StepAssembler(ROLES, T, sync=True)
    a.on_sync(0.0)
    assert a.on_value("current", 1.0, 0.0001) is None
    assert a.on_value("speed", 100.0, 0.0002) is None
    assert a.on_value("position", 2.0, 0.0003) is None
    s = a.on_value("planned_speed", 101.0, 0.0004)
    assert (s.time, s.current, s.speed, s.position, s.planned_speed) == (0.0, 1.0, 100.0, 2.0, 101.0)
    assert math.isnan(s.voltage)


def test_missing_frame_makes_the_step_incomplete_and_nothing_is_judged():
    a = StepAssembler(ROLES, T, sync=True)
    a.on_sync(0.0)
    a.on_value("current", 1.0, 0.0001)
    a.on_value("speed", 100.0, 0.0002)
    a.on_sync(0.001)
    assert a.incomplete == 1
    assert feed(a, 0.0011).time == 0.001


def test_duplicate_keeps_the_later_value_and_extra_frames_after_completion_are_dropped():
    a = StepAssembler(ROLES, T, sync=True)
    a.on_sync(0.0)
    a.on_value("speed", 50.0, 0.0001)  # a late frame of the previous step
    s = feed(a, 0.0002, speed=100.0)
    assert s.speed == 100.0 and a.duplicates == 1
    assert a.on_value("speed", 7.0, 0.0003) is None and a.duplicates == 2


def test_frames_before_the_first_sync_are_not_assembled():
    a = StepAssembler(ROLES, T, sync=True)
    assert feed(a, 0.0) is None
    assert a.unsynchronised == 4


def test_a_gap_breaks_continuity():
    a = StepAssembler(ROLES, T, sync=True)
    times = [0.0, 0.001, 0.002, 0.0045, 0.0055]  # 2.5 steps between the third and fourth
    continuity = []
    for t in times:
        a.on_sync(t)
        continuity.append(feed(a, t + 0.0001).continuous)
    assert continuity == [False, True, True, False, True]


def test_reset_after_the_bus_was_down_drops_the_open_step():
    a = StepAssembler(ROLES, T, sync=True)
    a.on_sync(0.0)
    feed(a, 0.0001)
    a.on_sync(0.001)
    a.on_value("speed", 1.0, 0.0011)
    a.reset()
    assert a.on_value("current", 1.0, 0.0012) is None and a.unsynchronised == 1
    a.on_sync(0.002)
    assert not feed(a, 0.0021).continuous


def test_without_sync_a_step_completes_when_every_role_has_come():
    a = StepAssembler(ROLES, T, sync=False)
    s1 = feed(a, 0.0)
    s2 = feed(a, 0.001)
    assert s1.time == 0.0 and s2.time == 0.001 and s2.continuous


def test_without_sync_a_stale_partial_step_is_dropped():
    a = StepAssembler(ROLES, T, sync=False)
    a.on_value("current", 1.0, 0.0)
    a.on_value("speed", 1.0, 0.0001)
    # the rest of the step never comes; the next step starts 1 ms later
    s = feed(a, 0.001)
    assert a.incomplete == 1
    assert s.time == 0.001


def test_without_sync_a_duplicate_within_half_a_step_is_counted():
    a = StepAssembler(ROLES, T, sync=False)
    a.on_value("speed", 1.0, 0.0)
    a.on_value("speed", 2.0, 0.0001)
    s = feed(a, 0.0002, speed=3.0)
    assert a.duplicates == 2 and s.speed == 3.0
