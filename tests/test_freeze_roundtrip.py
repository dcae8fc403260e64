"""Freeze frames end to end: every fault kind a drive raises gets a file, and replaying the file with
the same profile raises the same fault at the same moment.

The frames are those of tests/test_engine.py, which raise every fault kind (eq. 19, the measuring
system, a limit, no data, the residual, resistance and flux, and the bus: bus-off, whose file holds every
frame around it, error frames too).  Once through
``replay`` of their candump log, once through a live daemon on python-can's virtual bus with its
history; the freeze files are read back by ``replay`` and by python-can's candump reader.
"""

import dataclasses
import io
import json
import subprocess
import sys
import time

import can
import pytest
from rich.console import Console

from dcdiag_daemon.candump import read_candump
from dcdiag_daemon.commands.replay import Replay, replay_file
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.engine import Callbacks, HistoryWriter
from dcdiag_daemon.freeze.capture import CHECKPOINT_EVERY
from dcdiag_daemon.freeze.recorder import FreezeRecorder
from dcdiag_daemon.freeze.store import FreezeStore, state_header_name
from dcdiag_daemon.history import FaultHistory
from dcdiag_daemon.liveview import render
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import FrameSource, SimulatedDrive
from dcdiag_daemon.status import Snapshot

from .conftest import DRIVES
from .test_engine import candump_line, every_fault_log, play_in_real_time, timed
from .virtual_daemon import live_daemon

PROFILES = load_profiles([DRIVES / "x-axis.yaml"])
# what test_engine's every-fault log raises on the drive: its jam and sensor faults leave the model
# (residual), its jam's holding torque is an overload (load), its speed gain names the speed sensor
DRIVE_KINDS = {FaultKind.UNIDENTIFIABLE, FaultKind.MEASURING_SYSTEM, FaultKind.LIMIT_EXCEEDED, FaultKind.NO_DATA,
               FaultKind.RESIDUAL, FaultKind.LOAD, FaultKind.SPEED_SENSOR}
T0 = 1_797_170_000.0
BEFORE, AFTER = 2.0, 1.0


def header_of(path):
    return path.with_name(state_header_name(path.name))


def raises_of(events):
    return [(event.kind, event.time) for event in events if event.transition is Transition.RAISE]


def watching(seen):
    """An observer appending every fault event, the drives' and the bus's, to ``seen``."""
    return Callbacks(on_fault=lambda drive, event, now: seen.append(event),
                     on_bus_fault=lambda bus, event, freeze, message, now: seen.append(event))


def replayed(path, freeze_dir=None, profiles=PROFILES):
    """(kind, time) of each raise replaying ``path`` (as the daemon's pipeline times them), and the report."""
    seen = []
    replay = Replay(profiles, 0x7E, observers=[watching(seen)])
    if freeze_dir is not None:
        replay.freeze_frames(str(freeze_dir), BEFORE, AFTER)
    replay_file(replay, str(path))
    replay.finish()
    return raises_of(seen), replay.report()


def same_moment(a, b):
    """A raise's time to the microsecond a candump file keeps (the daemon's own times have more digits):
    a detector's is its step's, no data's the moment its drive's timeout ran out after its last step."""
    return abs(a - b) <= 1e-6


def assert_each_file_raises_its_fault(files, profiles=PROFILES):
    """``files``: (path, kind, time of the raise it was written for) of the drive of ``profiles``."""
    node = profiles[0].node_id
    for path, kind, raised in files:
        again, _ = replayed(path, profiles=profiles)
        assert any(k is kind and same_moment(t, raised) for k, t in again), (path, kind, raised, again)
        frames = list(can.CanutilsLogReader(str(path)))  # python-can reads it (an error frame's classes it drops)
        # the frames begin after the newest checkpoint of the drive's state at least BEFORE before the raise
        assert raised - BEFORE - CHECKPOINT_EVERY - 1e-6 <= frames[0].timestamp
        assert frames[-1].timestamp <= raised + AFTER + 1e-6
        # the drive's COB-IDs and SYNC; the bus's file has its error frames too (read as candump -L wrote them)
        frames = list(read_candump(str(path)))
        assert {can_id for _, can_id, _, _, _, error in frames if not error} <= {0x080, 0x180 + node, 0x280 + node}
        assert any(error for *_, error in frames) == (kind is FaultKind.BUS)


def test_replay_keeps_a_file_per_raise_that_replays_to_the_same_fault(tmp_path):
    log = tmp_path / "every-fault.log"
    log.write_text("".join(candump_line(m) for m in timed(every_fault_log(PROFILES[0]), T0)), encoding="ascii")
    raises, report = replayed(log, tmp_path / "freeze")
    assert {k for k, _ in raises} == DRIVE_KINDS | {FaultKind.BUS}
    assert {FaultKind[f["kind"].upper()] for f in report["drives"][0]["faults"]} == DRIVE_KINDS
    assert [f["kind"] for f in report["bus_faults"]] == ["bus"] and report["bus_faults"][0]["cleared"] is not None
    faults = report["drives"][0]["faults"] + report["bus_faults"]
    files = []
    for fault in faults:
        path = tmp_path / "freeze" / fault["freeze"].rsplit("/", 1)[1]
        assert path.is_file() and fault["freeze"] == str(path)
        kind = FaultKind[fault["kind"].upper()]
        [raised] = [t for k, t in raises if k is kind and abs(t - fault["raised"]) < 2e-3]
        files.append((path, kind, raised))
    assert len({p for p, _, _ in files}) == len(files) == len(list((tmp_path / "freeze").glob("*.log")))
    # each with its state header (the bus's has none: no detector state makes a bus-off), and nothing else
    drives = [p for p, kind, _ in files if kind is not FaultKind.BUS]
    assert sorted((tmp_path / "freeze").iterdir()) == sorted([p for p, _, _ in files] + [header_of(p) for p in drives])
    assert_each_file_raises_its_fault(files)
    # with another profile of the drive (another gamma, say) the state is not loaded, and the report says why
    path = next(p for p, kind, _ in files if kind is FaultKind.LOAD)
    replay = Replay([dataclasses.replace(PROFILES[0], gamma=PROFILES[0].gamma * 2)], 0x7E)
    replay_file(replay, str(path))
    assert replay.report()["state"] == {"file": str(header_of(path)), "drive": "x-axis", "applied": False,
                                        "after_step": pytest.approx(json.loads(header_of(path).read_text())["after_step"]),
                                        "why": "written with another profile of x-axis: the frames are judged alone"}


# A simulated fault per cause (TEAM.md's expected names), on the x-axis's own trajectory, the fault from 3 s on
# (the parameter-change detectors want 3 s of motion as their level), and the seconds simulated.  The current
# sensor's case is an offset: a gain is named R first, the mechanical fit following kM/J only seconds later.
CAUSE_CASES = (("resistance:x1.3@3s", 8.0), ("demagnetisation:x0.8@3s", 8.0), ("current-sensor:offset:0.6A@3s", 8.0),
               ("speed-sensor:gain:x1.1@3s", 8.0), ("position-sensor:gain:x1.1@3s", 8.0))
# The mechanical fit learns kM/J and kfr/J in commanded accelerations only (a load step at a constant plan reads
# as they would), so its kinds want a fault severe enough for the simulator's cnc trajectory: inertia x3 on the
# x-axis raises inertia 12.2 s after its onset (seeds 0, 1 and 7; x2 raised nothing within 16 s when this test
# was written); friction x5 and x10 raise nothing within 16 s on the x-axis, nor x10 on the z-axis, whose friction
# x20 raises friction 6.3-6.4 s after its onset (seeds 0-2 and 7).  (LOAD's round trip is the every-fault log's
# overload above.)
MECHANICAL_CASES = (("x-axis", "inertia:x3@3s", 16.0, FaultKind.INERTIA),
                    ("z-axis", "friction:x20@3s", 10.0, FaultKind.FRICTION))


def simulated_log(path, spec, seconds, profiles=PROFILES):
    source = FrameSource([SimulatedDrive(profiles[0], (parse_fault(spec),))], 7, horizon=seconds)
    messages = [(t, can.Message(arbitration_id=can_id, data=data, is_extended_id=extended, channel="vcan0"))
                for t, can_id, data, extended in source.chunk(round(seconds / profiles[0].step))]
    path.write_text("".join(candump_line(m) for m in timed(messages, T0)), encoding="ascii")


def test_each_cause_kinds_file_replays_to_its_raise(tmp_path):
    """Every kind a cause case raises (the cause kinds 7-14 and what raises beside them): the first file of
    each kind in each case, replayed alone, raises it at the same moment."""
    raised_kinds = set()
    for n, (spec, seconds) in enumerate(CAUSE_CASES):
        log = tmp_path / f"case-{n}.log"
        simulated_log(log, spec, seconds)
        raises, report = replayed(log, tmp_path / f"freeze-{n}")
        firsts = {}
        for fault in report["drives"][0]["faults"]:
            kind = FaultKind[fault["kind"].upper()]
            [raised] = [t for k, t in raises if k is kind and abs(t - fault["raised"]) < 2e-3]
            firsts.setdefault(kind, (tmp_path / f"freeze-{n}" / fault["freeze"].rsplit("/", 1)[1], kind, raised))
        assert_each_file_raises_its_fault(firsts.values())
        raised_kinds |= set(firsts)
    mechanical = {kind for *_, kind in MECHANICAL_CASES}
    causes = {kind for kind in FaultKind if kind >= FaultKind.RESISTANCE} - mechanical - {FaultKind.LOAD}
    assert causes <= raised_kinds, sorted(k.name for k in causes - raised_kinds)


@pytest.mark.parametrize("drive, spec, seconds, kind", MECHANICAL_CASES)
def test_the_mechanical_fits_kinds_file_replays_to_its_raise(tmp_path, drive, spec, seconds, kind):
    """Friction and inertia: the fit remembers seconds of excited motion before the file's frames begin, which
    only the state header carries; its first file, replayed alone, raises it at the same moment."""
    profiles = load_profiles([DRIVES / f"{drive}.yaml"])
    log = tmp_path / "case.log"
    simulated_log(log, spec, seconds, profiles)
    raises, report = replayed(log, tmp_path / "freeze", profiles)
    fault = next(f for f in report["drives"][0]["faults"] if FaultKind[f["kind"].upper()] is kind)
    [raised] = [t for k, t in raises if k is kind and abs(t - fault["raised"]) < 2e-3]
    assert_each_file_raises_its_fault([(tmp_path / "freeze" / fault["freeze"].rsplit("/", 1)[1], kind, raised)],
                                      profiles)


def test_the_live_daemon_keeps_freeze_frames_its_history_and_faults_command_name(tmp_path):
    seen = []
    store = FreezeStore(tmp_path / "freeze", channel="vcan0")
    store.start()
    history = FaultHistory(tmp_path)
    observers = [watching(seen), HistoryWriter(history)]

    def recorder(pipeline):
        return FreezeRecorder(store, PROFILES, pipeline.decoder, BEFORE, AFTER)

    with live_daemon(PROFILES, filtered=False, observers=observers, freeze=recorder) as live:
        t0 = time.time() + 0.5
        play_in_real_time(live, timed(every_fault_log(PROFILES[0]), t0))
        live.daemon.engine.close()  # as the daemon does at a stop: the last windows complete with what they have
        snapshot = live.daemon.engine.snapshot(time.time())
    history.close()
    raises = raises_of(seen)
    assert {k for k, _ in raises} == DRIVE_KINDS | {FaultKind.BUS}
    everything = FaultHistory(tmp_path).recent(100)
    # the bus is recorded as a drive named after its interface, node 0 (the alarm's DriveId), raised and cleared
    assert [(r.drive, r.node_id, r.action) for r in everything if r.fault == "bus"] == \
        [(live.daemon.engine.status.bus, 0, "raise"), (live.daemon.engine.status.bus, 0, "clear")]
    records = [r for r in everything if r.action == "raise"]
    # the history has the raises the observers saw, in their order (a loaded machine may add a no data)
    assert [r.fault for r in records] == [k.label for k, _ in raises]
    assert all(r.freeze is not None for r in records)
    # the live view and monitor (the snapshot as the status socket sends it) show the last three
    assert snapshot.freeze_files == tuple(r.freeze for r in records[-3:])
    sent = Snapshot.from_dict(json.loads(json.dumps(snapshot.to_dict(), allow_nan=True)))
    assert sent.freeze_files == snapshot.freeze_files
    console = Console(width=200, record=True, file=io.StringIO())
    console.print(render(sent))
    shown = console.export_text()
    assert all(r.freeze in shown for r in records[-3:]) and "freeze frames (newest first):" in shown
    files = [(tmp_path / r.freeze, kind, raised) for r, (kind, raised) in zip(records, raises)]
    assert all(path.is_file() for path, _, _ in files)
    # the detectors' raises (the first of each kind), and each file replays to its raise.  "No data"
    # is left to the replay test above: here the frames are sent by a thread of this process, which a
    # loaded machine starves, and a daemon that hears nothing for a while says "no data" on its own
    # clock, as it should, at moments no log holds.  (The daemon's times are its steady clock's, onto
    # which it moves the frames' stamps: the freeze files hold the frames so timed.)
    detectors = (FaultKind.UNIDENTIFIABLE, FaultKind.MEASURING_SYSTEM, FaultKind.LIMIT_EXCEEDED, FaultKind.RESIDUAL,
                 FaultKind.LOAD, FaultKind.BUS)
    expected = [next(f for f in files if f[1] is kind) for kind in detectors]
    assert_each_file_raises_its_fault(expected)
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "faults", "--state-dir", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=60)
    listed = json.loads(out.stdout)
    assert [(f["fault"], f["freeze"], f["freeze_kept"]) for f in listed] == \
        [(r.fault, r.freeze, True) for r in records]


def test_kill_9_of_the_daemon_while_a_freeze_frame_is_written(tmp_path):
    """The demo's jam raises; the daemon is killed while that raise's file is still a .part; the history
    stays parseable, and the next start removes the .part and says so."""
    import signal

    command = [sys.executable, "-m", "dcdiag_daemon", "--demo", "--no-tui", "--state-dir", str(tmp_path)]
    daemon = subprocess.Popen(command + ["--duration", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        # the raise: its file opened (a .part), then its history record appended
        while not (list((tmp_path / "freeze").glob("*.part")) and FaultHistory(tmp_path).recent(1)) \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(timeout=10)
    finally:
        daemon.kill()
        daemon.stderr.close()
    # the jam raises eq. 19 and the residual at one step: a file each, begun by the writer thread while the
    # loop appends the records; killed within their windows, a record's file is a .part, or not begun yet
    parts = list((tmp_path / "freeze").glob("*.part"))
    records = FaultHistory(tmp_path).recent(10)
    assert parts and records and all(r.action == "raise" for r in records)
    assert not list((tmp_path / "freeze").glob("*.log"))
    assert {r.freeze for r in records} <= {f"freeze/{p.name[:-len('.part')]}" for p in parts} | \
        {r.freeze for r in records if not list((tmp_path / "freeze").glob(r.freeze.split("/")[1] + "*"))}
    again = subprocess.run(command + ["--duration", "1"], capture_output=True, text=True, timeout=60)
    assert f"FREEZE removed {len(parts)} incomplete freeze-frame file(s) a crash left in" in again.stderr
    assert not list((tmp_path / "freeze").glob("*.part"))
