"""The daemon's CiA 301 heartbeat, as a CANopen master (the canopen library) and cantools see it.

CiA 301's NMT error control: COB-ID 0x700 + node id, one byte, 0x00 the
boot-up message, 0x05 operational.  The master is ``canopen.RemoteNode``'s
NMT heartbeat consumer (``nmt.state``, ``nmt.wait_for_heartbeat``, its
heartbeat callbacks); the frames are decoded by cantools from
drives/dcdiag.dbc, not by the daemon's own code.
"""

import threading
import time

import can
import canopen
import cantools
import pytest

from dcdiag_daemon import cli
from dcdiag_daemon.daemon import DaemonOptions
from dcdiag_daemon.errors import TransmitQueueFull
from dcdiag_daemon.heartbeat import Heartbeat
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES
from .test_canopen_master import LEAD, scenario, two_drives
from .test_daemon import make_daemon, steps
from .virtual_daemon import live_daemon

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
NODE = 0x7E
HEARTBEAT_ID = 0x700 + NODE  # CiA 301: 0x77E


class Sent:
    """A transmit that keeps (time, can_id, data) of each frame, on a clock the test sets."""

    def __init__(self):
        self.now = 0.0
        self.frames: list[tuple[float, int, bytes]] = []
        self.refuse = False

    def __call__(self, can_id: int, data: bytes) -> None:
        if self.refuse:
            raise TransmitQueueFull("full")
        self.frames.append((self.now, can_id, data))


def ticked(heartbeat: Heartbeat, sent: Sent, times) -> None:
    for t in times:
        sent.now = t
        heartbeat.tick(t)


def test_boot_up_then_operational_on_a_schedule_that_late_ticks_do_not_move():
    heartbeat, sent = Heartbeat(NODE, 0.1), Sent()
    heartbeat.transmit = sent
    # a loop ticking every 7 ms, each tick up to 3 ms late (never on a multiple of 0.1 s, which the
    # schedule's sums of 0.1 would make a matter of rounding): the heartbeats keep 0, 0.1, 0.2 ... s
    ticks = [0.0] + [k * 0.007 + (k * 7919 % 31) * 1e-4 + 5e-5 for k in range(1, 1430)]  # 10 s
    ticked(heartbeat, sent, ticks)
    states = [DB.decode_message(can_id, data)["NmtState"] for _, can_id, data in sent.frames]
    assert {can_id for _, can_id, _ in sent.frames} == {0x77E}
    assert str(states[0]) == "boot_up" and all(str(s) == "operational" for s in states[1:])
    times = [t for t, _, _ in sent.frames[1:]]
    assert len(times) == 101  # at 0, 0.1, ..., 10.0 s: no drift, however late each tick
    for k, t in enumerate(times):
        first_tick_due = min(x for x in ticks if x >= k * 0.1)
        assert t == first_tick_due


def test_after_a_stall_it_starts_afresh_and_a_refused_one_is_not_repeated():
    heartbeat, sent = Heartbeat(NODE, 1.0), Sent()
    heartbeat.transmit = sent
    ticked(heartbeat, sent, [0.0, 0.5, 1.0])
    ticked(heartbeat, sent, [4.25])  # the loop stalled 3.25 s: one heartbeat, not the three missed
    ticked(heartbeat, sent, [4.5, 5.0, 5.25])
    assert [t for t, _, _ in sent.frames] == [0.0, 0.0, 1.0, 4.25, 5.25]
    sent.refuse = True
    ticked(heartbeat, sent, [6.25, 6.3, 6.5])
    sent.refuse = False
    ticked(heartbeat, sent, [7.0, 7.25])
    assert [t for t, _, _ in sent.frames][5:] == [7.25] and heartbeat.dropped == 1


def test_a_refused_boot_up_is_tried_again_first():
    heartbeat, sent = Heartbeat(NODE, 1.0), Sent()
    heartbeat.transmit = sent
    sent.refuse = True
    ticked(heartbeat, sent, [0.0, 0.5])
    sent.refuse = False
    ticked(heartbeat, sent, [0.9, 1.0])
    assert [(t, data) for t, _, data in sent.frames] == [(1.0, b"\x00"), (1.0, b"\x05")]


def test_no_bus_no_heartbeat():
    heartbeat = Heartbeat(NODE, 1.0)
    heartbeat.tick(0.0)  # transmit None: the bus is not open
    assert heartbeat.sent == 0 and not heartbeat.booted


def test_the_daemon_loop_sends_it_on_its_clock_between_frames():
    # 2.5 s of a drive's frames (SYNC and two TPDOs at 1 kHz) as fast as the loop takes them, the
    # daemon's clock following their stamps: boot-up and heartbeat at the open, then one each second
    daemon, _, buses, clock = make_daemon([steps(1000.0, 2500, 100.0, 100.0)])
    daemon.run()
    sent = [(t, str(DB.decode_message(m.arbitration_id, m.data)["NmtState"])) for t, m in buses[0].heartbeats]
    assert sent[:2] == [(1000.0, "boot_up"), (1000.0, "operational")]
    assert [round(t - 1000.0, 3) for t, _ in sent[2:]] == [1.0, 2.0]  # the first frame at or after each second
    assert daemon.heartbeat.transmit is None  # the bus closed: nothing more goes out


class MasterNmt:
    """A CANopen master's heartbeat consumer of the daemon's node, joined before the daemon starts."""

    def __init__(self, channel: str):
        self.network = canopen.Network()
        self.node = canopen.RemoteNode(NODE, canopen.ObjectDictionary())
        self.network.add_node(self.node)
        self.states: list[int] = []
        self.node.nmt.add_heartbeat_callback(self.states.append)
        self.network.connect(interface="virtual", channel=channel)

    def close(self):
        self.network.disconnect()


def test_a_canopen_master_sees_the_boot_up_then_operational_on_its_period_under_load():
    channel = "heartbeat-master"
    master = MasterNmt(channel)
    options = DaemonOptions(node_id=NODE, heartbeat_ms=100)
    try:
        with live_daemon(two_drives(), options, channel=channel) as live:
            assert master.node.nmt.wait_for_heartbeat(5) == "OPERATIONAL"
            # two drives at 1 kHz, 6 frames a step, for 2 s: the loop is busy with them throughout
            start = time.time()
            live.play(scenario(start + LEAD, 2.0, {}), LEAD)
            live.stop()
            stopped = time.time()
            heartbeats = live.captured(HEARTBEAT_ID)
            time.sleep(0.35)
            assert live.captured(HEARTBEAT_ID) == []  # nothing after the stop
        assert not live.thread.is_alive()
        states = [str(DB.decode_message(m.arbitration_id, m.data)["NmtState"]) for m in heartbeats]
        assert states[0] == "boot_up" and set(states[1:]) == {"operational"}
        assert master.states[0] == 0 and set(master.states[1:]) == {5}
        assert master.node.nmt.state == "OPERATIONAL"
        times = [m.timestamp for m in heartbeats[1:]]
        # throughout the load, never more than its schedule holds (no burst), and most of what it holds
        # on a machine whose other loads may stall the loop (the schedule itself: the tests above)
        span = times[-1] - times[0]
        assert span >= 1.9 and span / 0.1 / 2 <= len(times) - 1 <= round(span / 0.1)
        assert max(b - a for a, b in zip(times, times[1:])) < 1.0
        assert stopped - start > 2.0
    finally:
        master.close()


@pytest.mark.parametrize("options", [DaemonOptions(node_id=NODE, listen_only=True),
                                     DaemonOptions(node_id=NODE, heartbeat_ms=0)], ids=["listen-only", "0 ms"])
def test_no_heartbeat_listen_only_or_at_0_ms(options):
    with live_daemon(two_drives(), options) as live:
        assert live.daemon.heartbeat is None
        live.play(scenario(time.time() + LEAD, 0.3, {}), LEAD)
        live.stop()
        assert live.captured(HEARTBEAT_ID) == []


@pytest.mark.parametrize("value", ["-1", "65536", "1.5", "often"])
def test_a_heartbeat_period_is_0_to_65535_ms(value, capsys):
    assert cli.main(["-c", "x", "--heartbeat-ms", value]) == 64
    assert "a heartbeat period is 0 (none) to 65535 ms" in capsys.readouterr().err
