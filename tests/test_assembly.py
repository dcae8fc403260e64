"""Assembling a drive's frames into steps: separate, late, twice or not at all."""

import math

import pytest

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


# -- the SYNC counter, the step clock and the profile's tolerance (issue 13 item 4) --------------


def steps_of(a, syncs):
    """Each (stamp, counter) a SYNC and a whole step after it; (continuous, time) of each sample."""
    out = []
    for stamp, counter in syncs:
        a.on_sync(stamp, counter)
        s = feed(a, stamp + 1e-4)
        out.append((s.continuous, s.time))
    return out


def test_the_counter_tells_late_steps_from_lost_ones_whatever_the_stamps_say():
    a = StepAssembler(ROLES, T, sync=True)
    # counters 1, 2, 3 stamped 0, 3.1 ms, 3.2 ms (the second late, the third early against it): one
    # step after the other; then counter 5: step 4 was lost, though it came on time (its stamp 4 ms)
    got = steps_of(a, [(0.0, 1), (0.0031, 2), (0.0032, 3), (0.0040, 5), (0.0050, 6)])
    assert [c for c, _ in got] == [False, True, True, False, True]
    assert a.lost == 1 and a.incomplete == 0


def test_the_counter_wraps_at_its_overflow_value():
    a = StepAssembler(ROLES, T, sync=True, sync_counter=240)
    got = steps_of(a, [(0.0, 239), (0.001, 240), (0.002, 1), (0.004, 3)])
    assert [c for c, _ in got] == [False, True, True, False] and a.lost == 1
    b = StepAssembler(ROLES, T, sync=True, sync_counter=10)  # a producer whose 0x1019 is 10
    assert [c for c, _ in steps_of(b, [(0.0, 9), (0.001, 10), (0.002, 1)])] == [False, True, True]


def test_a_silence_longer_than_the_counters_turn_counts_its_turns_by_the_stamps():
    a = StepAssembler(ROLES, T, sync=True)
    # counter 7, then 0.5 s later counter 27: 20 steps, or 260, or 500: the stamps say 500 (two turns)
    steps_of(a, [(0.0, 7), (0.500, 27)])
    assert a.lost == 499


def test_a_sync_later_than_the_timeout_follows_a_pause_whatever_its_counter():
    a = StepAssembler(ROLES, T, sync=True, timeout=0.05)
    # counters 1, 2, 3, but the third 90 ms after the second: the producer paused, and the steps
    # around the pause are not T apart; the clock starts afresh there, with the next step continuous
    got = steps_of(a, [(0.0, 1), (0.001, 2), (0.091, 3), (0.092, 4)])
    assert got == [(False, 0.0), (True, 0.001), (False, 0.091), (True, 0.092)] and a.lost == 0


def test_the_step_clock_goes_on_over_a_silence_and_restarts_only_off_its_schedule():
    a = StepAssembler(ROLES, T, sync=True, timeout=0.05)
    # counters 1 .. 100 on schedule (0 .. 99 ms), then 300 steps without SYNC; the next, counter 161, is
    # stamped 1.5 ms late at 401.5 ms: 61 steps by the counter plus one turn (the 302.5 ms passed say
    # so), lost 300; judged afresh, but timed on the old schedule: 400 ms, the origin moved by the
    # stamp's 1.5 ms / 101 (the 101st stamp averaged) = 0.0149 ms
    got = steps_of(a, [(k * T, k + 1) for k in range(100)] + [(0.4015, 161)])
    assert a.lost == 300 and got[-1][0] is False
    assert got[-1][1] == pytest.approx(0.4 + 1.5e-3 / 101, abs=1e-9)
    # a counter 100 ahead 10 ms later is 90 ms off its schedule (beyond the timeout): the clock restarts there
    b = StepAssembler(ROLES, T, sync=True, timeout=0.05)
    assert steps_of(b, [(0.0, 1), (0.001, 2), (0.011, 102)])[-1] == (False, pytest.approx(0.011))


def test_syncs_received_faster_than_the_step_keep_their_steps_continuous_by_the_counter():
    # a log played as a burst: 3,000 SYNCs 0.05 ms apart, the counter advancing by one each time; the
    # step clock (1 ms a step) runs ahead of the stamps and restarts from one whenever it is more than
    # the timeout ahead, but the counter says each SYNC is the next step: none lost, none judged afresh
    a = StepAssembler(ROLES, T, sync=True, timeout=0.05)
    got = steps_of(a, [(k * 5e-5, k % 240 + 1) for k in range(3000)])
    assert len(got) == 3000 and all(c for c, _ in got[1:]) and a.lost == 0


def test_a_repeated_sync_is_the_same_step():
    a = StepAssembler(ROLES, T, sync=True)
    a.on_sync(0.0, 4)
    feed(a, 0.0001)
    a.on_sync(0.0002, 4)  # a log's duplicate: its frames are the step's duplicates, nothing is lost
    assert feed(a, 0.0003) is None and a.duplicates == 4 and a.lost == 0


def test_the_step_clock_takes_the_jitter_out_of_the_steps_times():
    import random

    rng = random.Random(3)
    a = StepAssembler(ROLES, T, sync=True)
    # stamps jittered uniformly by +-2 ms (sd 2 ms / sqrt(3) = 1.15 ms): after a few hundred steps
    # each step's time is within 0.25 ms of its schedule 5 + k T, a quarter step (an exponential
    # mean over 256 stamps: sd 1.15 ms / sqrt(2 * 256 - 1) = 0.05 ms; 0.25 ms is 5 sd)
    syncs = [(5.0 + k * T + rng.uniform(-2e-3, 2e-3), k % 240 + 1) for k in range(2000)]
    got = steps_of(a, syncs)
    assert all(c for c, _ in got[1:])
    assert max(abs(t - (5.0 + k * T)) for k, (_, t) in enumerate(got) if k >= 500) < 2.5e-4


def test_on_schedule_stamps_are_the_steps_times():
    a = StepAssembler(ROLES, T, sync=True)
    got = steps_of(a, [(10.0 + k * T, k + 1) for k in range(100)])
    assert max(abs(t - (10.0 + k * T)) for k, (_, t) in enumerate(got)) < 1e-12


def test_without_a_counter_the_tolerance_tells_a_late_step_from_a_lost_one():
    # with a tolerance of 2.5 ms, a SYNC stamped 2 ms late is the next step, one 3.1 ms late is after a
    # lost one; with the default, half a step, the first is a loss too (the rule of 1.5 T before)
    for tolerance, expected in ((2.5e-3, [False, True, True, False]), (None, [False, False, True, False])):
        a = StepAssembler(ROLES, T, sync=True, tolerance=tolerance)
        got = steps_of(a, [(0.0, 0), (0.003, 0), (0.004, 0), (0.0081, 0)])
        assert [c for c, _ in got] == expected, tolerance


def test_a_counter_out_of_the_profiles_range_is_no_counter():
    a = StepAssembler(ROLES, T, sync=True, sync_counter=10)
    # 11 cannot be a counter that wraps at 10: the stamps judge that step (on time: the next one)
    assert [c for c, _ in steps_of(a, [(0.0, 9), (0.001, 11), (0.002, 1)])] == [False, True, True]


def test_without_sync_the_tolerance_sets_staleness_and_continuity():
    a = StepAssembler(ROLES, T, sync=False, tolerance=2e-3)
    assert feed(a, 0.0).continuous is False
    # its frames spread over 1.5 ms (jitter): still one step, and 2.9 ms after the last (<= T + 2 ms)
    a.on_value("current", 1.0, 0.0029)
    a.on_value("speed", 1.0, 0.0035)
    a.on_value("position", 1.0, 0.0040)
    s = a.on_value("planned_speed", 1.0, 0.0044)
    assert s is not None and s.continuous and a.incomplete == 0
