"""Alarm frames: every raise and clear, repeats, a hard rate bound, a full queue survived."""

import math
from collections import deque

import pytest

from dcdiag_daemon.alarms import AlarmSender
from dcdiag_daemon.errors import TransmitQueueFull
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent


class Recorder:
    def __init__(self):
        self.frames = []
        self.now = 0.0

    def __call__(self, can_id, data):
        self.frames.append((self.now, can_id, bytes(data)))


def raise_(kind=FaultKind.UNIDENTIFIABLE, value=-1.0):
    return FaultEvent(0.0, kind, Transition.RAISE, value)


def clear(kind=FaultKind.UNIDENTIFIABLE):
    return FaultEvent(0.0, kind, Transition.CLEAR, 0.5)


def test_raise_and_clear_go_out_at_once_with_emcy_id_and_counter():
    rec = Recorder()
    sender = AlarmSender(rec, node_id=0x7E)
    sender.submit(3, raise_(), now=0.0)
    sender.submit(3, clear(), now=0.1)
    assert [(cid, data[3], data[4], data[7]) for _, cid, data in rec.frames] == [(0xFE, 3, 1, 0), (0xFE, 3, 0, 1)]


def test_active_fault_is_repeated_at_the_repeat_interval():
    rec = Recorder()
    sender = AlarmSender(rec, node_id=0x7E, repeat_interval=5.0)
    sender.submit(1, raise_(), now=0.0)
    for t in [x * 0.5 for x in range(1, 25)]:  # 0.5 ... 12 s
        rec.now = t
        sender.flush(t)
    assert [t for t, _, _ in rec.frames] == [0.0, 5.0, 10.0]


def test_storm_on_32_drives_never_exceeds_the_rate_in_any_second():
    rec = Recorder()
    sender = AlarmSender(rec, node_id=0x7E, max_rate=20, repeat_interval=1.0)
    t = 0.0
    for cycle in range(200):  # 10 s of every drive raising and clearing twice a second
        for drive in range(1, 33):
            rec.now = t
            sender.submit(drive, raise_() if cycle % 2 == 0 else clear(), now=t)
        t += 0.05
        rec.now = t
        sender.flush(t)
    times = [ft for ft, _, _ in rec.frames]
    window = deque()
    for ft in times:
        window.append(ft)
        while window[0] <= ft - 1.0:
            window.popleft()
        assert len(window) <= 20
    assert len(times) >= 20 * 9  # the budget is used, not wasted
    assert sender.counts.dropped_backlog > 0 and sender.backlog <= 256


def test_full_transmit_queue_drops_and_counts_without_raising():
    def full(can_id, data):
        raise TransmitQueueFull("ENOBUFS")

    sender = AlarmSender(full, node_id=0x7E)
    sender.submit(1, raise_(), now=0.0)
    sender.submit(1, clear(), now=0.0)
    assert sender.counts.dropped_queue_full == 2 and sender.counts.sent == 0


def test_any_other_send_error_is_counted_not_raised(caplog):
    def broken(can_id, data):
        raise OSError("gone")

    sender = AlarmSender(broken, node_id=0x7E)
    for _ in range(3):
        sender.submit(1, raise_(), now=0.0)
    assert sender.counts.send_errors == 3
    assert len([r for r in caplog.records if "cannot send alarm" in r.message]) == 1


def test_listen_only_sends_nothing():
    sender = AlarmSender(None, node_id=0x7E)
    sender.submit(1, raise_(value=-math.inf), now=0.0)
    assert sender.counts.suppressed_listen_only == 1 and sender.counts.sent == 0


@pytest.mark.parametrize("node", [1, 0x7E, 127])
def test_alarm_id_is_emcy_of_the_daemon_node(node):
    rec = Recorder()
    AlarmSender(rec, node_id=node).submit(1, raise_(), now=0.0)
    assert rec.frames[0][1] == 0x080 + node


def test_the_rate_bound_counts_a_frame_when_its_send_returns():
    # the caller's `now` was read before a slow batch (an fsync per event): 0.5 s late here
    clock = {"t": 0.0}
    sent = []

    def slow(can_id, data):
        clock["t"] += 0.05
        sent.append(clock["t"])

    sender = AlarmSender(slow, node_id=0x7E, max_rate=5, clock=lambda: clock["t"])
    for drive in range(1, 11):
        sender.submit(drive, raise_(), now=0.0)
    for t in (0.6, 1.05, 1.3):
        clock["t"] = max(clock["t"], t)
        sender.flush(t)
    # never 6 frames within one second on the bus's clock
    assert all(b - a > 1.0 for a, b in zip(sent, sent[5:]))
