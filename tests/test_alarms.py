"""Alarm frames: every raise and clear, repeats, a hard rate bound, a full queue survived."""

import math
from collections import deque

import pytest

from canopen.emcy import EmcyConsumer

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


def fields(frames):
    """(DriveId, Fault, ErrorCode, ErrorRegister) of each frame (drives/dcdiag.dbc's layout)."""
    return [(data[3], data[4], data[0] | data[1] << 8, data[2]) for _, _, data in frames]


UNID = int(FaultKind.UNIDENTIFIABLE)
RESET = (0, 0, 0x0000, 0x00)  # the start's error reset: DriveId 0, nothing active


def test_the_first_frame_is_an_error_reset_then_raise_and_clear_go_out_at_once_with_emcy_id_and_counter():
    rec = Recorder()
    sender = AlarmSender(rec, node_id=0x7E)
    sender.flush(0.0)
    sender.submit(3, raise_(), now=0.0)
    sender.submit(3, clear(), now=0.1)
    assert [cid for _, cid, _ in rec.frames] == [0xFE] * 3
    assert fields(rec.frames) == [RESET, (3, UNID, 0xFF01, 0x81), (3, 0, 0x0000, 0x00)]
    assert [data[7] for _, _, data in rec.frames] == [0, 1, 2]  # Counter


def test_a_clear_while_other_faults_stay_active_is_a_reset_then_the_others_again():
    # the case: x-axis (1) jammed 2-6 s, y-axis (2) 3-4 s; a master empties its list on 0x0000
    rec = Recorder()
    master = EmcyConsumer()
    sender = AlarmSender(lambda can_id, data: (rec(can_id, data), master.on_emcy(can_id, data, rec.now)),
                         node_id=0x7E)
    sender.flush(0.0)
    listed = []
    for t, drive, event in [(2.0, 1, raise_()), (3.0, 2, raise_()), (4.0, 2, clear()), (6.0, 1, clear())]:
        rec.now = t
        sender.submit(drive, event, now=t)
        listed.append(sorted((e.data[0], e.data[1]) for e in master.active))
    assert fields(rec.frames) == [RESET, (1, UNID, 0xFF01, 0x81), (2, UNID, 0xFF01, 0x81),
                                  (2, 0, 0x0000, 0x81),  # y cleared; the register: errors remain
                                  (1, UNID, 0xFF01, 0x81),  # x again
                                  (1, 0, 0x0000, 0x00)]
    assert listed == [[(1, UNID)], [(1, UNID), (2, UNID)], [(1, UNID)], []]


def test_active_fault_is_repeated_at_the_repeat_interval():
    rec = Recorder()
    sender = AlarmSender(rec, node_id=0x7E, repeat_interval=5.0)
    sender.submit(1, raise_(), now=0.0)
    for t in [x * 0.5 for x in range(1, 25)]:  # 0.5 ... 12 s
        rec.now = t
        sender.flush(t)
    assert [t for t, _, _ in rec.frames] == [0.0, 0.0, 5.0, 10.0]  # the start's reset, the raise, 2 repeats


def test_full_transmit_queue_drops_and_counts_without_raising_and_the_newest_state_goes_out_later():
    rec = Recorder()
    full = [True]

    def transmit(can_id, data):
        if full[0]:
            raise TransmitQueueFull("ENOBUFS")
        rec(can_id, data)

    sender = AlarmSender(transmit, node_id=0x7E)
    sender.flush(0.0)
    sender.submit(1, raise_(), now=0.0)
    sender.submit(1, clear(), now=0.0)
    assert sender.counts.dropped_queue_full == 3 and sender.counts.sent == 0
    sender.submit(2, raise_(), now=0.0)
    full[0] = False
    sender.flush(0.01)
    # what is true now: drive 1 has nothing to say, drive 2 is raised
    assert fields(rec.frames) == [(0, 0, 0x0000, 0x81), (2, UNID, 0xFF01, 0x81)]  # the reset: an error remains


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
    assert sender.counts.suppressed_listen_only == 2 and sender.counts.sent == 0  # the start's reset, the raise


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


class Storm:
    """32 drives, each raising and clearing at random (seeded) every 50 ms for 10 s, then steady
    for 15 s (half of them raised), then all healed for 20 s; the sender flushed every 10 ms as the
    daemon does. Kept: the truth and each frame, for pictures a master can be asked about."""

    DRIVES = 32
    TICK = 0.01

    def __init__(self, rate: int, seed: int = 5):
        import random

        rng = random.Random(seed)
        self.rate = rate
        self.master = EmcyConsumer()
        self.frames: list[tuple[float, int, int]] = []  # time, DriveId, Fault
        self.truth = {d: False for d in range(1, self.DRIVES + 1)}
        self.now = 0.0
        sender = AlarmSender(self._transmit, node_id=0x7E, max_rate=rate, repeat_interval=5.0)
        self.samples = []  # (time, truth, per-drive picture, master's list)
        steps = round(45.0 / self.TICK)
        for k in range(steps):
            t = self.now = k * self.TICK
            if t < 10.0 and k % 5 == 0:
                changes = [d for d in self.truth if rng.random() < 0.5]
            elif abs(t - 10.0) < 1e-9:
                changes = [d for d in self.truth if self.truth[d] != (d % 2 == 0)]
            elif abs(t - 25.0) < 1e-9:
                changes = [d for d in self.truth if self.truth[d]]
            else:
                changes = []
            for d in changes:
                self.truth[d] = not self.truth[d]
                sender.submit(d, raise_() if self.truth[d] else clear(), now=t)
            sender.flush(t)
            self.samples.append((t, dict(self.truth), self.picture(), self.listed()))

    def _transmit(self, can_id, data):
        self.frames.append((self.now, data[3], data[4]))
        self.master.on_emcy(can_id, data, self.now)

    def picture(self) -> dict[int, bool]:
        """Each drive's state as its last alarm frame says it (raised or not)."""
        last = {}
        for _, drive, fault in self.frames:
            last[drive] = fault != 0
        return {d: last.get(d, False) for d in self.truth}

    def listed(self) -> set[int]:
        """The drives of the faults in the canopen master's list (EmcyConsumer.active)."""
        return {e.data[0] for e in self.master.active}

    def wrong_since(self, t0: float, t1: float) -> float:
        """The longest any one drive's picture stayed wrong without a break between t0 and t1."""
        longest, since = 0.0, {}
        for t, truth, picture, _ in self.samples:
            if not t0 <= t <= t1:
                continue
            for d in truth:
                if truth[d] != picture[d]:
                    since.setdefault(d, t)
                    longest = max(longest, t - since[d])
                else:
                    since.pop(d, None)
        return longest


@pytest.mark.parametrize("rate", [5, 20])
def test_a_storm_on_32_drives_keeps_the_bound_starves_no_drive_and_the_picture_converges(rate):
    storm = Storm(rate)
    times = [t for t, _, _ in storm.frames]
    # the bound: never rate + 1 frames within one second (a sliding window)
    assert all(b - a >= 1.0 for a, b in zip(times, times[rate:]))
    assert len([t for t in times if t < 10.0]) >= rate * 9  # the storm used the budget
    # no drive starves: none stays wrong longer than it takes to correct every drive once
    bound = Storm.DRIVES / rate + 1.0
    assert storm.wrong_since(0.0, 45.0) <= bound
    # converged after each last change: within (drives changed) / rate + 1 s, per drive and in the
    # master's list, which (after a reset) lacks every active fault until it is announced again
    for t_change, t_end in ((10.0, 25.0), (25.0, 45.0)):
        k = next(i for i, s in enumerate(storm.samples) if s[0] >= t_change - 1e-9)
        truth_at, picture_before = storm.samples[k][1], storm.samples[k - 1][2]
        changed = sum(1 for d in truth_at if truth_at[d] != picture_before[d])
        active = sum(truth_at.values())
        for t, truth, picture, listed in storm.samples:
            if t_change + changed / rate + 1.0 <= t < t_end:
                assert picture == truth, t
            if t_change + (changed + active) / rate + 1.0 <= t < t_end:
                assert listed == {d for d in truth if truth[d]}, t
