"""One event engine: the live daemon and ``replay`` say the same for the same frames.

The frames are played once through a live daemon on python-can's virtual
bus (in real time, the daemon on the wall clock) and once through
``replay`` of their candump log (on the log's
clock); the alarm frames both send are decoded with cantools from the
shipped DBC.  The log raises every fault kind: eq. 19 (a jam), the
measuring system (a speed reading 10 % high), a technical limit (a current
reading 15 A over), no data (the drive's frames stop while SYNC goes on)
and the bus (bus-off error frames).
"""

import itertools
import threading
import time

import can
import cantools
import pytest

from dcdiag_daemon.commands.replay import Replay, replay_file
from dcdiag_daemon.core.decision import FaultKind
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.daemon import Daemon, DaemonOptions
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import FrameSource, SimulatedDrive

from .conftest import DRIVES

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
ALARM_ID = 0x0FE  # EMCY of the daemon's default node id 0x7E
BUS_OFF = 0x040  # linux/can/error.h CAN_ERR_BUSOFF
LEAD = 0.2  # s the frames' timestamps run ahead of the wall clock, so a late send is never silence
_channels = itertools.count()

FAULTS = ("jam:5Nm@1s-2s", "speed-sensor:gain:x1.1@3s-4s", "current-sensor:offset:15A@4.5s-5s")
SILENT = (5.5, 5.7)  # s: the drive's TPDOs are missing, SYNC goes on
BUS_OFF_AT = 5.8


def every_fault_log(profile, t0: float) -> list[can.Message]:
    """6 s of the x-axis at 1 kHz with every fault kind, as messages timed from ``t0``."""
    source = FrameSource([SimulatedDrive(profile, tuple(parse_fault(s) for s in FAULTS))], 7, horizon=6.0)
    messages = []
    for t, can_id, data, extended in source.chunk(6000):
        if SILENT[0] <= t < SILENT[1] and can_id != 0x080:
            continue
        if BUS_OFF_AT <= t < BUS_OFF_AT + 1e-3 and can_id == 0x080:
            messages += [can.Message(timestamp=t0 + t, arbitration_id=BUS_OFF, is_error_frame=True,
                                     data=bytes(8), channel="vcan0")] * 2
        messages.append(can.Message(timestamp=t0 + t, arbitration_id=can_id, data=data, is_extended_id=extended,
                                    channel="vcan0"))
    return messages


def live_alarms(profiles, messages) -> list[can.Message]:
    """The alarm frames a daemon on the virtual bus sends while ``messages`` are played in real time."""
    channel = f"engine-{next(_channels)}"
    # no kernel-style filters: python-can filters error frames by id on the virtual bus, SocketCAN does not
    daemon = Daemon(lambda ids: can.Bus(channel, interface="virtual"), Pipeline(profiles, time.time()), channel,
                    None, DaemonOptions(node_id=0x7E))
    capture = can.Bus(channel, interface="virtual")
    sender = can.Bus(channel, interface="virtual", preserve_timestamps=True)
    thread = threading.Thread(target=daemon.run)
    thread.start()
    try:
        while daemon.bus is None:
            time.sleep(0.01)
        for msg in messages:
            ahead = msg.timestamp - LEAD - time.time()
            if ahead > 0.002:
                time.sleep(ahead)
            sender.send(msg)
        deadline = time.monotonic() + 30
        while daemon.engine.pipeline.counts.received < len(messages) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert daemon.engine.pipeline.counts.received == len(messages)
        # stopped while the last frame's time is still ahead: live, the drive would go silent next,
        # which a log cannot tell
        time.sleep(LEAD / 4)
    finally:
        daemon.stop_requested.set()
        thread.join()
        alarms = []
        while (msg := capture.recv(0)) is not None:
            if msg.arbitration_id == ALARM_ID:
                alarms.append(msg)
        capture.shutdown()
        sender.shutdown()
    return alarms


def candump_line(msg: can.Message) -> str:
    """The line ``candump -L`` prints; an error frame keeps its classes in the id (python-can's
    writer keeps only CAN_ERR_BUSERROR, which would lose the bus-off)."""
    if msg.is_error_frame:
        ident = f"{0x20000000 | msg.arbitration_id:08X}"
    else:
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"({msg.timestamp:.6f}) {msg.channel} {ident}#{msg.data.hex().upper()}\n"


def replayed_alarms(profiles, messages, path) -> list[bytes]:
    path.write_text("".join(candump_line(m) for m in messages), encoding="ascii")
    sent = []
    replay = Replay(profiles, 0x7E, transmit=lambda can_id, data: sent.append((can_id, data)))
    replay_file(replay, str(path))
    assert {can_id for can_id, _ in sent} <= {ALARM_ID}
    return [data for _, data in sent]


def decoded(data: bytes) -> dict:
    return DB.decode_message(ALARM_ID, data, decode_choices=False)


def test_the_live_daemon_and_replay_send_the_same_alarm_frames_for_every_fault_kind(tmp_path):
    profiles = load_profiles([DRIVES / "x-axis.yaml"])
    messages = every_fault_log(profiles[0], time.time() + 1.0 + LEAD)
    replayed = [decoded(d) for d in replayed_alarms(profiles, messages, tmp_path / "every-fault.log")]
    live = [decoded(m.data) for m in live_alarms(profiles, messages)]
    # drives/dcdiag.dbc's Fault values; node 1 is the x-axis, DriveId 0 the bus
    raised = {(a["DriveId"], a["Fault"]) for a in replayed if a["Fault"]}
    assert raised == {(1, int(FaultKind.UNIDENTIFIABLE)), (1, int(FaultKind.MEASURING_SYSTEM)),
                      (1, int(FaultKind.LIMIT_EXCEEDED)), (1, int(FaultKind.NO_DATA)), (0, int(FaultKind.BUS))}
    assert len(live) == len(replayed)
    for a, b in zip(live, replayed):
        if a["Fault"] == FaultKind.NO_DATA:
            # the silence is measured at the first check after it passed the timeout: checks
            # run every 10 ms, of the wall clock live and of the log's clock in replay
            assert a["Metric"] == pytest.approx(b["Metric"], abs=0.011)
            a, b = dict(a, Metric=None), dict(b, Metric=None)
        assert a == b
