"""End to end on python-can's virtual bus, in process: simulated drives -> daemon -> alarm frames.

The alarm frames are decoded with cantools from the shipped DBC.
"""

import time

import can
import cantools
import pytest

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.engine import Callbacks
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import FrameSource, SimulatedDrive

from .conftest import DRIVES
from .virtual_daemon import live_daemon

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))


def judge(profiles, drives, steps, seed=7):
    """Play ``steps`` simulated steps onto a virtual bus judged by a daemon; returns (events, alarms, daemon)."""
    # Simulated first, then sent faster than real time: the frames' own clock must never fall
    # behind the wall clock, or the daemon would rightly see the drives go silent.
    source = FrameSource(drives, seed, horizon=steps * drives[0].profile.step)
    frames = source.chunk(steps)
    events = []
    with live_daemon(profiles, observers=[Callbacks(on_fault=lambda d, event, now: events.append((d.name, event)))]) \
            as live:
        source.t0 = time.time() + 0.1
        for t, can_id, data, extended in frames:
            live.sender.send(can.Message(timestamp=source.t0 + t, arbitration_id=can_id, data=data,
                                         is_extended_id=extended))
        live.wait_settled(len(frames))
        live.stop()
        alarms = [DB.decode_message(m.arbitration_id, m.data) for m in live.captured(0x0FE)]
    return events, alarms, live.daemon, source


def test_a_healthy_drive_raises_no_alarm_over_100000_steps():
    profiles = load_profiles([DRIVES / "x-axis.yaml"])
    events, alarms, daemon, _ = judge(profiles, [SimulatedDrive(profiles[0])], 100_000)
    drive = daemon.engine.drives()[0]
    # the cnc cycle dwells at rest 0.7 s of every 3 s: about 77 % of the steps are judged
    assert 70_000 < drive.steps_judged < 80_000
    assert events == [] and [(a["DriveId"], str(a["Fault"])) for a in alarms] == [(0, "cleared")]  # start reset
    assert daemon.engine.pipeline.counts.malformed == 0 and daemon.engine.status.errors == 0


FAULTS = [
    # a jam the motor cannot overcome: 5 N*m > kM * I_max = 0.3 * 12 = 3.6 N*m
    ("jam:5Nm@1s-2s", FaultKind.UNIDENTIFIABLE),
    # the speed reading drops out while the drive is commanded to move
    ("speed-sensor:dropout@1s-2s", FaultKind.UNIDENTIFIABLE),
    # the torque collapses: the drive stops following its command
    ("demagnetisation:x0.1@1s-2s", FaultKind.UNIDENTIFIABLE),
]


@pytest.mark.parametrize("spec, kind", FAULTS)
def test_each_visible_fault_raises_its_alarm_within_bounded_steps_and_clears(spec, kind):
    profiles = load_profiles([DRIVES / "x-axis.yaml"])
    fault = parse_fault(spec)
    events, alarms, daemon, source = judge(profiles, [SimulatedDrive(profiles[0], (fault,))], 3500)
    start = source.t0 + fault.start
    raised = [e for _, e in events if e.kind is kind and e.transition is Transition.RAISE]
    assert raised, f"{spec}: no {kind.label} raised; events {events}"
    # the x-axis cnc cycle is at cruise at 1 s; raise_count 10 steps, plus the drive's own reaction
    assert 0.0 <= raised[0].time - start <= 0.05
    cleared = [e for _, e in events if e.kind is kind and e.transition is Transition.CLEAR]
    # cleared once the drive follows again: after the fault ends, or (a weakened motor) when the
    # cycle asks only what it can still do
    assert cleared and cleared[-1].time > raised[0].time
    decoded = [(a["DriveId"], str(a["Fault"])) for a in alarms]
    assert (1, kind.label) in decoded and (1, "cleared") in decoded
    # a cause kind (7-14) clears only on evidence gathered in excited motion, seconds of it: not within this run;
    # nor may the residual: a jam held at the feed is raised at its onset and fits the model again once the
    # state estimator has learnt its torque, which is no evidence, and the plan's conditions it failed in
    # (the feed, the ramp it was released in) do not come again within the run (core.decision)
    active = [k for k in daemon.engine.drives()[0].active if k < FaultKind.RESISTANCE]
    assert kind not in active and set(active) <= {FaultKind.RESIDUAL}


def test_three_axes_judged_together_only_the_faulty_one_alarms():
    profiles = load_profiles([DRIVES])
    drives = [SimulatedDrive(p, (parse_fault("jam:30Nm@1s"),) if p.name == "y-axis" else ()) for p in profiles]
    events, alarms, daemon, _ = judge(profiles, drives, 2000)
    assert {name for name, _ in events} == {"y-axis"}, events
    assert {a["DriveId"] for a in alarms[1:]} == {2}  # after the start's error reset
