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

import time

import can
import cantools

from dcdiag_daemon.commands.replay import Replay, replay_file
from dcdiag_daemon.core.decision import FaultKind
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import FrameSource, SimulatedDrive

from .conftest import DRIVES
from .virtual_daemon import live_daemon

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
ALARM_ID = 0x0FE  # EMCY of the daemon's default node id 0x7E
BUS_OFF = 0x040  # linux/can/error.h CAN_ERR_BUSOFF
LEAD = 0.5  # s the frames' timestamps run ahead of the wall clock, so a late send is never silence

FAULTS = ("jam:5Nm@1s-2s", "speed-sensor:gain:x1.1@3s-4s", "current-sensor:offset:15A@4.5s-5s")
SILENT = (5.5, 5.7)  # s: the drive's TPDOs are missing, SYNC goes on
BUS_OFF_AT = 5.8


def every_fault_log(profile) -> list[tuple[float, can.Message]]:
    """6 s of the x-axis at 1 kHz with every fault kind: (time from the start, message)."""
    source = FrameSource([SimulatedDrive(profile, tuple(parse_fault(s) for s in FAULTS))], 7, horizon=6.0)
    messages = []
    for t, can_id, data, extended in source.chunk(6000):
        if SILENT[0] <= t < SILENT[1] and can_id != 0x080:
            continue
        if BUS_OFF_AT <= t < BUS_OFF_AT + 1e-3 and can_id == 0x080:
            messages += [(t, can.Message(arbitration_id=BUS_OFF, is_error_frame=True, data=bytes(8),
                                         channel="vcan0"))] * 2
        messages.append((t, can.Message(arbitration_id=can_id, data=data, is_extended_id=extended, channel="vcan0")))
    return messages


def timed(log, t0: float) -> list[can.Message]:
    """The messages of ``log`` timed from ``t0``, in whole microseconds as a candump log keeps them,
    so that the daemon and replay see the very same times."""
    return [can.Message(timestamp=round(t0 + t, 6), arbitration_id=m.arbitration_id, data=m.data,
                        is_extended_id=m.is_extended_id, is_error_frame=m.is_error_frame, channel=m.channel)
            for t, m in log]


def play_in_real_time(live, messages) -> list[can.Message]:
    """The alarm frames the live daemon sends while ``messages`` are played, each ``LEAD`` before its time."""
    live.play(messages, LEAD, timeout=30)
    # stopped while the last frame's time is still ahead: live, the drive would go silent next,
    # which a log cannot tell
    live.stop()
    return live.captured(ALARM_ID)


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
    log = every_fault_log(profiles[0])
    with live_daemon(profiles, filtered=False) as live:
        messages = timed(log, time.time() + LEAD)
        sent = [decoded(m.data) for m in play_in_real_time(live, messages)]
    replayed = [decoded(d) for d in replayed_alarms(profiles, messages, tmp_path / "every-fault.log")]
    # drives/dcdiag.dbc's Fault values; node 1 is the x-axis, DriveId 0 the bus
    raised = {(a["DriveId"], a["Fault"]) for a in replayed if a["Fault"]}
    # the jam and the sensor faults leave the model (residual); the jam's holding torque is an overload (load),
    # the speed gain names the speed sensor; the current offset goes to U0, no longer to R^ and kE^
    assert raised == {(1, int(FaultKind.UNIDENTIFIABLE)), (1, int(FaultKind.MEASURING_SYSTEM)),
                      (1, int(FaultKind.LIMIT_EXCEEDED)), (1, int(FaultKind.NO_DATA)), (0, int(FaultKind.BUS)),
                      (1, int(FaultKind.RESIDUAL)), (1, int(FaultKind.LOAD)), (1, int(FaultKind.SPEED_SENSOR))}
    assert sent == replayed
