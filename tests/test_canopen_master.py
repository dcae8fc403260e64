"""A CANopen master follows the daemon's EMCY alarms: the canopen library's RemoteNode(...).emcy.

The master joins the daemon's virtual bus as a plant's PLC would
(``canopen.Network``, a ``RemoteNode`` for the daemon's node id 0x7E) and
keeps, as every CiA 301 master does, one list of active errors for the
daemon: ``RemoteNode.emcy.active``, emptied by an EMCY with error code
0x0000.  Through overlapping faults of two drives, repeats, a bus-off and a
restart of the daemon, that list must name exactly the faults the daemon
holds active (DriveId and Fault, the first two manufacturer bytes of
drives/dcdiag.dbc's layout).
"""

import threading
import time
from dataclasses import replace

import can
import canopen
import cantools

from dcdiag_daemon.core.decision import FaultKind
from dcdiag_daemon.daemon import DaemonOptions
from dcdiag_daemon.engine import Callbacks
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES
from .virtual_daemon import live_daemon

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
TPDO1, TPDO2 = DB.get_message_by_name("TPDO1"), DB.get_message_by_name("TPDO2")
NODE = 0x7E
BUS_OFF = 0x040  # linux/can/error.h CAN_ERR_BUSOFF
LEAD = 0.5  # s the frames' timestamps run ahead of the wall clock, so a late send is never silence
SETTLED = 0.15  # s after a change by which the master must hold it (frames cross threads here)
UNID = int(FaultKind.UNIDENTIFIABLE)
BUS = int(FaultKind.BUS)


def two_drives():
    """The x-axis twice, as nodes 1 and 2: both judge the frames below the same way."""
    x = load_profiles([DRIVES / "x-axis.yaml"])[0]
    return [replace(x, name=f"axis-{n}", node_id=n, frames=replace(x.frames, id_offset=n)) for n in (1, 2)]


def scenario(t0: float, seconds: float, stalls: dict[int, tuple[float, float]], bus_off_at=None):
    """The frames of ``seconds`` at 1 kHz from ``t0``, a SYNC and two TPDOs per drive a step: each drive
    moving at its planned 100 rad/s (its angle advancing with it), or, within ``stalls`` (node -> (from,
    to) s), stalled (speed 0, the angle held); a bus-off error frame at ``bus_off_at``."""
    out, angle = [], {1: 0.0, 2: 0.0}
    for k in range(round(seconds * 1000)):
        t = k * 1e-3
        if bus_off_at is not None and abs(t - bus_off_at) < 5e-4:
            out.append(can.Message(timestamp=t0 + t, arbitration_id=BUS_OFF, is_error_frame=True, data=bytes(8)))
        out.append(can.Message(timestamp=t0 + t, arbitration_id=0x080, data=b"", is_extended_id=False))
        for node in (1, 2):
            a, b = stalls.get(node, (0.0, 0.0))
            speed = 0.0 if a <= t < b else 100.0
            angle[node] += speed * 1e-3
            out.append(can.Message(timestamp=t0 + t, arbitration_id=0x180 + node, is_extended_id=False,
                                   data=TPDO1.encode({"PositionActual": angle[node], "VelocityActual": speed})))
            out.append(can.Message(timestamp=t0 + t, arbitration_id=0x280 + node, is_extended_id=False,
                                   data=TPDO2.encode({"CurrentActual": 1.0, "VelocityDemand": 100.0,
                                                      "VoltageActual": 30.0})))
    return out


class Master:
    """A CANopen master on the bus, following the daemon's EMCY: what its list held, and when."""

    def __init__(self, channel: str):
        self.network = canopen.Network()
        self.node = canopen.RemoteNode(NODE, canopen.ObjectDictionary())
        self.network.add_node(self.node)
        self.seen: list[tuple[float, set]] = []
        self.lock = threading.Lock()
        self.node.emcy.add_callback(self._on_emcy)
        self.network.connect(interface="virtual", channel=channel)

    def _on_emcy(self, entry):
        with self.lock:
            self.seen.append((time.time(), self.listed()))

    def listed(self) -> set[tuple[int, int]]:
        return {(e.data[0], e.data[1]) for e in self.node.emcy.active}

    def listed_at(self, t: float) -> set:
        with self.lock:
            before = [listed for when, listed in self.seen if when <= t]
        return before[-1] if before else set()

    def close(self):
        self.network.disconnect()


class Truth:
    """The faults the daemon holds active, and when each changed (its own clock: the wall clock)."""

    def __init__(self):
        self.changes: list[tuple[float, set]] = []
        self.active: set = set()
        self.observer = Callbacks(on_fault=self._on_fault, on_line=self._on_line)

    def _set(self, key, raised: bool):
        self.active = self.active | {key} if raised else self.active - {key}
        self.changes.append((time.time(), set(self.active)))

    def _on_fault(self, drive, event, now):
        self._set((drive.node_id, int(event.kind)), event.transition.value == "raise")

    def _on_line(self, line):
        if line.text.startswith(("RAISE bus", "CLEAR bus")):
            self._set((0, BUS), line.text.startswith("RAISE"))


def play(live, messages):
    live.play(messages, LEAD)


def assert_master_followed(master: Master, truth: Truth, until: float):
    """After each change settled, up to the next, the master's list is the daemon's active faults."""
    checked = 0
    marks = truth.changes + [(until, truth.active)]
    for (t, active), (t_next, _) in zip(marks, marks[1:]):
        if t_next - t > 2 * SETTLED:
            assert master.listed_at(t + SETTLED) == active, (t, active, master.seen)
            assert master.listed_at(t_next - 0.01) == active, (t_next, active, master.seen)
            checked += 1
    return checked


def test_a_canopen_master_holds_the_daemons_active_faults_through_overlaps_repeats_and_a_bus_off():
    profiles = two_drives()
    truth = Truth()
    options = DaemonOptions(node_id=NODE, alarm_repeat=0.4)  # repeats several times within each fault
    with live_daemon(profiles, options, filtered=False, observers=[truth.observer]) as live:
        master = Master(live.channel)
        try:
            # node 1 stalled 0.3-3.0 s, node 2 0.6-1.2 s (overlapping); a bus-off at 2.0 s while node 1 is raised;
            # each change half a second or more from the next, so that a daemon a loaded machine delays by a
            # few hundred ms still leaves them apart (the check below needs 2 * SETTLED between two)
            play(live, scenario(time.time() + LEAD, 3.8, {1: (0.3, 3.0), 2: (0.6, 1.2)}, bus_off_at=2.0))
            time.sleep(0.3)
            until = time.time()
            live.stop()
            time.sleep(0.1)
            # the changes, as the daemon made them: node 2's faults raised and cleared while node 1's
            # stood, the bus raised and cleared, node 1 cleared last (eq. 19, and beside it the residual)
            states = [{node for node, _ in active} for _, active in truth.changes]
            both = states.index({1, 2})
            assert {1} in states[both:] and states[-1] == set()
            assert any((0, BUS) in active for _, active in truth.changes)
            # the case: with node 2 cleared, node 1 still stands in the master's list
            assert assert_master_followed(master, truth, until) >= 4
            assert master.listed() == set()
            # repeats went out (the list holds a repeat twice; the set is what a master acts on)
            assert len(master.node.emcy.log) > len(truth.changes) + 4
        finally:
            master.close()


def test_after_a_restart_the_master_holds_what_the_new_daemon_holds():
    profiles = two_drives()
    with live_daemon(profiles, filtered=False) as first:
        master = Master(first.channel)
        # nodes 1 and 2 stalled when the first daemon stops: the master lists both
        play(first, scenario(time.time() + LEAD, 0.2, {1: (0.05, 0.2), 2: (0.05, 0.2)}))
        time.sleep(0.2)
        first.stop()
    try:
        held = {(d.node_id, int(k)) for d in first.daemon.engine.drives() for k in d.active}
        assert {node for node, _ in held} == {1, 2} and master.listed() == held
        # a new daemon on the same bus; its history held node 1's fault active, which it carries over
        # (issue 14's part, through the seam it uses once the bus is open); node 2's fault is gone
        def carry_over(daemon):
            daemon.engine.alarms.carry_over(1, FaultKind.UNIDENTIFIABLE, -1.0, daemon.clock())

        with live_daemon(profiles, filtered=False, on_ready=carry_over, channel=first.channel):
            time.sleep(0.3)
            assert master.listed() == {(1, UNID)}  # node 2 dropped, node 1 kept
            reset = master.node.emcy.log[-2]
            assert reset.code == 0x0000 and reset.register == 0x81  # the start's reset: an error remains
    finally:
        master.close()


def test_under_the_rate_bound_the_master_converges():
    rate = 2
    profiles = two_drives()
    truth = Truth()
    options = DaemonOptions(node_id=NODE, max_alarm_rate=rate)
    with live_daemon(profiles, options, filtered=False, observers=[truth.observer]) as live:
        master = Master(live.channel)
        try:
            # both stalled from 0.05 s; node 2 well again from 0.3 s (cleared 200 steps later), node 1 not
            play(live, scenario(time.time() + LEAD, 0.8, {1: (0.05, 0.8), 2: (0.05, 0.3)}))
            assert (1, UNID) in truth.active and (2, UNID) not in truth.active
            # then the drives fall silent ("no data" for both): wait for the truth to stand still, then
            # for the bound, (drives changed + faults active) / rate + 1 s, with every drive changed
            while True:
                t_last, count = truth.changes[-1][0], len(truth.changes)
                time.sleep(max(0.0, t_last + (2 + len(truth.active)) / rate + 1.0 - time.time()))
                if len(truth.changes) == count:
                    break
            assert master.listed() == truth.active
            live.stop()
            times = [m.timestamp for m in live.captured(0x080 + NODE)]
            assert all(b - a >= 1.0 - 1e-3 for a, b in zip(times, times[rate:]))  # the bound, on the bus
        finally:
            master.close()
