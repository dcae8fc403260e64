"""Fault state across a restart (after kill -9) and a reload (issue 14 items 2, 5 and 6).

Each daemon runs in process on a scripted bus and a fake clock; what it
sends is decoded with cantools, what it records is read back from the
history file.  A restart is a second daemon on the same state directory,
which is what ``kill -9`` leaves (every history line is fsync-ed before the
alarm goes out: tests/test_history.py kills a writer to show it).
"""

import threading
from dataclasses import replace

import can
import cantools

from dcdiag_daemon.commands.run import _carry_over
from dcdiag_daemon.daemon import Daemon, DaemonOptions, Hooks
from dcdiag_daemon.engine import Callbacks, HistoryWriter
from dcdiag_daemon.history import FaultHistory, HistoryRecord
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.status import summary_line

from .conftest import DRIVES
from .test_daemon import ScriptedBus

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
TPDO1, TPDO2 = DB.get_message_by_name("TPDO1"), DB.get_message_by_name("TPDO2")
ALARM_ID = 0x0FE
# Without their voltage channel: the steps here stall a drive on paper (its angle and current do not
# follow), which the state estimator's detectors would also raise; these tests are about carrying faults over.
X, Y = (replace(p, frames=replace(p.frames, voltage=None))
        for p in (load_profiles([DRIVES / "x-axis.yaml"])[0], load_profiles([DRIVES / "y-axis.yaml"])[0]))


class Clock:
    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


def step(t, node=1, speed=100.0, planned=100.0):
    return [can.Message(timestamp=t, arbitration_id=0x080, data=b"", is_extended_id=False),
            can.Message(timestamp=t + 1e-4, arbitration_id=0x180 + node, is_extended_id=False,
                        data=TPDO1.encode({"PositionActual": speed * t % 1000, "VelocityActual": speed})),
            can.Message(timestamp=t + 2e-4, arbitration_id=0x280 + node, is_extended_id=False,
                        data=TPDO2.encode({"CurrentActual": 1.0, "VelocityDemand": planned, "VoltageActual": 30.0}))]


def steps(t0, n, nodes=(1,), **kw):
    return [m for k in range(n) for node in nodes for m in step(t0 + k * 1e-3, node, **kw)
            if node == nodes[0] or m.arbitration_id != 0x080]


class Bus(ScriptedBus):
    """test_daemon's scripted bus, with callables in the script (called as they come), alarms decoded."""

    def recv(self, timeout=None):
        while self.script and callable(self.script[0]):
            self.script.pop(0)()
        return super().recv(timeout)

    def send(self, msg, timeout=None):
        if msg.arbitration_id != 0x700 + 0x7E:  # the alarms, not the heartbeat (tests/test_heartbeat.py)
            self.sent.append((self.clock.t, DB.decode_message(msg.arbitration_id, msg.data)))


def run(profiles, script, history, clock, reload=None, restore=False, repeat=5.0, daemon_ref=None):
    """A daemon on ``script``; ``daemon_ref[0]`` is the daemon (for the script's callables)."""
    ref = daemon_ref if daemon_ref is not None else []
    bus = Bus(script, clock, ref)
    lines = []

    def on_ready():
        if restore:
            _carry_over(ref[0], history)

    daemon = Daemon(lambda ids: bus, Pipeline(profiles, clock()), "test", None,
                    DaemonOptions(node_id=0x7E, alarm_repeat=repeat), Hooks(on_ready=on_ready, reload=reload),
                    clock=clock, wall=clock,
                    observers=[HistoryWriter(history), Callbacks(on_line=lambda line: lines.append(line.text))])
    ref.append(daemon)
    daemon.run()
    return daemon, bus.sent, lines


def alarms(sent):
    return [(a["DriveId"], str(a["Fault"])) for _, a in sent]


def history_of(history):
    return [(r.drive, r.fault, r.action) for r in history.recent(100)]


def test_a_fault_active_at_kill_is_carried_over_then_cleared_on_the_bus_and_in_the_history(tmp_path):
    history = FaultHistory(tmp_path)
    clock = Clock()
    run([X], steps(1000.0, 50) + steps(1000.05, 30, speed=0.0), history, clock)  # stalls: raised
    assert history_of(history) == [("x-axis", "unidentifiable", "raise")]
    # restarted: the drive runs well; x-axis.yaml clears after 200 good steps in a row
    daemon, sent, lines = run([X], steps(2000.0, 300), FaultHistory(tmp_path), Clock(2000.0), restore=True)
    # the start's error reset (a master drops its list from before), then re-announced at once: still active
    assert alarms(sent)[:2] == [(0, "cleared"), (1, "unidentifiable")]
    assert alarms(sent)[-1] == (1, "cleared") and alarms(sent).count((1, "cleared")) == 1
    assert any(line.startswith("CARRIED OVER x-axis (node 1) unidentifiable") for line in lines)
    assert history_of(history) == [("x-axis", "unidentifiable", "raise"), ("x-axis", "unidentifiable", "clear")]
    assert daemon.engine.drives()[0].state == "ok"


def test_a_carried_over_fault_shows_as_such_until_judged_again_and_one_still_there_is_confirmed(tmp_path):
    history = FaultHistory(tmp_path)
    run([X], steps(1000.0, 50) + steps(1000.05, 30, speed=0.0), history, Clock())
    # restarted, at rest (not judged): carried over; then stalled again: confirmed, with no second raise
    daemon, sent, _ = run([X], steps(2000.0, 20, speed=0.0, planned=0.0), FaultHistory(tmp_path), Clock(2000.0),
                          restore=True)
    assert daemon.engine.drives()[0].state == "carried over"
    daemon, sent, _ = run([X], steps(3000.0, 50, speed=0.0), FaultHistory(tmp_path), Clock(3000.0), restore=True)
    assert daemon.engine.drives()[0].state == "fault"
    assert history_of(history) == [("x-axis", "unidentifiable", "raise")]


def test_a_fault_of_a_drive_no_longer_in_the_profiles_is_cleared_at_start(tmp_path):
    history = FaultHistory(tmp_path)
    history.append(HistoryRecord("2024-05-01T12:00:00.000Z", "w-axis", 9, "no_data", "raise", None, "old"))
    _, sent, _ = run([X], steps(2000.0, 20), FaultHistory(tmp_path), Clock(2000.0), restore=True)
    assert alarms(sent) == [(9, "cleared")]
    assert history_of(history)[-1] == ("w-axis", "no_data", "clear")


def test_a_bus_off_active_at_kill_is_cleared_at_start_as_the_bus_opened_anew(tmp_path):
    history = FaultHistory(tmp_path)
    history.append(HistoryRecord("2024-05-01T12:00:00.000Z", "can0", 0, "bus", "raise", None, "RAISE bus can0 bus"))
    _, sent, lines = run([X], steps(2000.0, 20), FaultHistory(tmp_path), Clock(2000.0), restore=True)
    assert alarms(sent) == [(0, "cleared")]
    assert history_of(history)[-1] == ("can0", "bus", "clear")
    assert "CLEAR bus can0 bus: the bus was opened anew since it was raised" in lines


def reload_at(daemon_ref, loaded):
    """Script items: ask for a reload, let its thread load, and go on once it has."""
    return [lambda: daemon_ref[0].reload_requested.set(), None, lambda: loaded.wait(10)]


def loader(profiles, loaded):
    def load():
        loaded.set()
        return profiles

    return load


def test_a_reload_keeps_an_unchanged_drives_fault_without_a_second_raise(tmp_path):
    history = FaultHistory(tmp_path)
    loaded, daemon_ref = threading.Event(), []
    script = steps(1000.0, 50) + steps(1000.05, 30, speed=0.0)  # stalls: raised
    script += reload_at(daemon_ref, loaded) + steps(1000.1, 100, speed=0.0)  # still stalled after the reload
    daemon, sent, lines = run([X], script, history, Clock(), reload=loader([X], loaded), daemon_ref=daemon_ref)
    assert any(line.startswith("RELOAD done") for line in lines)
    assert alarms(sent) == [(0, "cleared"), (1, "unidentifiable")]  # the start's error reset, the raise
    assert history_of(history) == [("x-axis", "unidentifiable", "raise")]


def test_a_reload_that_removes_a_faulted_drive_clears_it_once_and_repeats_it_no_more(tmp_path):
    history = FaultHistory(tmp_path)
    loaded, daemon_ref = threading.Event(), []
    script = steps(1000.0, 50, nodes=(1, 2)) + steps(1000.05, 30, nodes=(1, 2), speed=0.0)  # both stall
    script += reload_at(daemon_ref, loaded)
    script += steps(1000.1, 12_000, speed=0.0)  # 12 s more of the x-axis stalled: two repeats of its alarm
    daemon, sent, lines = run([X, Y], script, history, Clock(), reload=loader([X], loaded), daemon_ref=daemon_ref)
    assert alarms(sent)[:3] == [(0, "cleared"), (1, "unidentifiable"), (2, "unidentifiable")]  # start reset first
    after = alarms(sent)[3:]
    assert after.count((2, "cleared")) == 1 and (2, "unidentifiable") not in after
    # x-axis's again after node 2's error reset (a master's list emptied), then its repeats every 5 s
    assert after.count((1, "unidentifiable")) == 3 and after[:2] == [(2, "cleared"), (1, "unidentifiable")]
    assert history_of(history)[-1] == ("y-axis", "unidentifiable", "clear")


def test_a_reload_that_hangs_blocks_no_frame_and_fails_in_one_line_at_its_deadline(tmp_path):
    history = FaultHistory(tmp_path)
    clock = Clock()
    release = threading.Event()
    daemon_ref = []
    script = [lambda: daemon_ref[0].reload_requested.set()] + steps(1000.0, 500) + [None] * int(11 / 0.02)
    try:
        daemon, sent, lines = run([X], script, history, clock, reload=release.wait, daemon_ref=daemon_ref)
    finally:
        release.set()
    assert daemon.engine.drives()[0].steps_judged >= 490  # judged while the reload hung
    (failed,) = [line for line in lines if line.startswith("RELOAD failed")]
    assert failed == "RELOAD failed, old profiles kept: loading took longer than 10 s"


def test_the_summary_after_a_reload_counts_frames_on(tmp_path):
    history = FaultHistory(tmp_path)
    clock = Clock()
    daemon_ref = []
    script = steps(1000.0, 1000) + [lambda: daemon_ref[0].reload_requested.set(), None] + steps(1001.0, 300)
    daemon, _, _ = run([X], script, history, clock, reload=lambda: [replace(X, gamma=0.4)], daemon_ref=daemon_ref)
    daemon.engine.sample(clock.t)
    summary = summary_line(daemon.engine.snapshot(clock.t))
    assert daemon.engine.pipeline.counts.received == 3 * 1300
    assert " -" not in summary.split("frames/s")[0].rsplit(";", 1)[1]


def test_a_full_state_directory_silences_no_alarm(tmp_path):
    # history.jsonl on /dev/full: every append is ENOSPC, as on a full disk
    (tmp_path / "history.jsonl").symlink_to("/dev/full")
    daemon, sent, lines = run([X], steps(1000.0, 50) + steps(1000.05, 30, speed=0.0), FaultHistory(tmp_path), Clock())
    assert alarms(sent) == [(0, "cleared"), (1, "unidentifiable")]  # the start's error reset, the raise
    assert sum("ERROR reporting a fault: OSError" in line for line in lines) == 1  # said once, counted
    assert daemon.engine.status.errors == 1
