"""Judging that survives real bus timing (issue 13 item 4): jittered stamps, batches, a loaded start.

The frames of simulated drives go through the live daemon's loop on a
scripted bus whose clock is the test's (never the wall clock): each frame is
stamped as a loaded gateway stamps it (its schedule +- 2 ms) and handed over
as a USB adapter hands frames over (in batches of up to 10 ms, in bus order).
Against the same frames stamped on their schedule and handed over at once,
the verdicts must be the same, on a healthy log, a jam and a log of every
fault kind of a drive: no raise more, every fault cleared after it ends, "no
data" never but in a silence and then once, and each raise and clear within
one step.  With the
CiA 301 SYNC counter the counter tells the steps; without it, the profile's
``frames.tolerance``.
"""

from __future__ import annotations

import random
from dataclasses import replace

import can
import pytest

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.faults import parse_fault
from dcdiag_daemon.daemon import Daemon, DaemonOptions
from dcdiag_daemon.engine import Callbacks
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import FrameSource, SimulatedDrive

from .conftest import DRIVES
from .test_daemon import Clock, ScriptedBus

T = 1e-3  # the x-axis profile's step
START = 1000.0  # the test clock's time when the daemon starts
JITTER = 2e-3  # +- s on every stamp
BATCH = 10e-3  # s: the longest an adapter holds frames before it hands them over


class GatewayBus(ScriptedBus):
    """A bus that hands over ``(arrival, message)`` at their arrival on the test's clock; then stops the daemon.

    An empty ``recv`` waits until the next arrival or its timeout, whichever is first; ``starved``:
    a wait that times out lasts until the next arrival instead (the process got no CPU meanwhile,
    like the sender: a loaded machine, or another thread holding the GIL).
    """

    def __init__(self, deliveries, clock: Clock, daemon_ref: list, starved: bool = False):
        super().__init__([], clock, daemon_ref)
        self.queue = list(reversed(deliveries))
        self.starved = starved
        self.overran = 0

    def recv(self, timeout=None):
        if not self.queue:
            self.daemon_ref[0].stop_requested.set()
            return None
        arrival, msg = self.queue[-1]
        if arrival <= self.clock.t:
            self.queue.pop()
            return msg
        if arrival <= self.clock.t + timeout:
            self.clock.t = arrival
        elif self.starved:
            self.clock.t = arrival
            self.overran += 1
        else:
            self.clock.t += timeout
        return None


def run(profile, deliveries, starved=False):
    """The daemon on ``deliveries``: [(kind, transition, time)] of every fault event, in order, and the daemon."""
    clock = Clock()
    clock.t = START
    ref = [None]
    events = []
    buses = []

    def on_fault(drive, event, now):
        events.append((event.kind, event.transition, event.time))

    def open_bus(ids):
        buses.append(GatewayBus(deliveries, clock, ref, starved))
        return buses[-1]

    daemon = Daemon(open_bus, Pipeline([profile], clock()), "test", None, DaemonOptions(node_id=0x7E, heartbeat_ms=0),
                    clock=clock, wall=clock, observers=[Callbacks(on_fault=on_fault)])
    ref[0] = daemon
    daemon.run()
    daemon.bus_used = buses[0]
    return events, daemon


def drive_frames(profile, faults=(), seconds=4.0, seed=11, counter=True):
    """(schedule time, message) of ``seconds`` of the drive from START, SYNC with the CiA 301 counter or empty."""
    source = FrameSource([SimulatedDrive(profile, tuple(parse_fault(f) for f in faults))], seed, t0=START,
                         horizon=seconds)
    out = []
    for t, can_id, data, extended in source.chunk(round(seconds / T)):
        if can_id == 0x080 and not counter:
            data = b""
        out.append((t, can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended)))
    return out


def on_schedule(frames):
    """Stamped on the schedule, handed over at once."""
    return [(t, msg) for t, msg in frames]


def as_a_loaded_gateway(frames, seed=5):
    """Stamps +- JITTER, uniformly and independently (a frame may be stamped before the SYNC it follows);
    handed over in batches: the schedule cut into spans of up to BATCH, each span's frames at its end."""
    rng = random.Random(seed)
    out, end = [], frames[0][0]
    for t, msg in frames:
        while t >= end:
            end += rng.uniform(0.2e-3, BATCH)
        stamped = can.Message(timestamp=t + rng.uniform(-JITTER, JITTER), arbitration_id=msg.arbitration_id,
                              data=msg.data, is_extended_id=msg.is_extended_id)
        out.append((end, stamped))
    return out


def x_axis(**frames):
    profile = load_profiles([DRIVES / "x-axis.yaml"])[0]
    return replace(profile, frames=replace(profile.frames, **frames)) if frames else profile


def assert_same_verdicts(undisturbed, disturbed):
    assert [(k, tr) for k, tr, _ in disturbed] == [(k, tr) for k, tr, _ in undisturbed]
    for (_, _, a), (_, _, b) in zip(undisturbed, disturbed):
        assert abs(a - b) <= T, (a, b)  # within one step


JAM = "jam:5Nm@1s-2s"  # more than the x-axis motor can give: it stalls, and moves again after


@pytest.mark.parametrize("counter, tolerance", [(True, None), (False, 3e-3)], ids=["sync counter", "tolerance"])
def test_jitter_and_batches_change_no_verdict_of_a_healthy_drive_nor_of_a_jam(counter, tolerance):
    profile = x_axis(tolerance=tolerance)
    healthy = drive_frames(profile, counter=counter)
    assert run(profile, on_schedule(healthy))[0] == []
    events, daemon = run(profile, as_a_loaded_gateway(healthy))
    assert events == []  # no raise, and no "no data"
    assert daemon.engine.pipeline.drives[0].assembler.lost == 0

    jammed = drive_frames(profile, [JAM], counter=counter)
    reference, _ = run(profile, on_schedule(jammed))
    raised = {k for k, tr, _ in reference if tr is Transition.RAISE}
    assert FaultKind.UNIDENTIFIABLE in raised and FaultKind.NO_DATA not in raised
    disturbed, _ = run(profile, as_a_loaded_gateway(jammed))
    assert_same_verdicts(reference, disturbed)
    # every fault of kinds 1-6 raised is cleared at the end, the last after the jam ended (at 2 s); the jam's
    # overload (load, a cause kind) clears only on evidence from excited motion, seconds of it
    for kind in (k for k in raised if k < FaultKind.RESISTANCE):
        assert [tr for k, tr, _ in disturbed if k is kind][-1] is Transition.CLEAR
    assert disturbed[-1][2] > START + 2.0


def test_without_the_counter_or_a_tolerance_the_jitter_breaks_the_steps_apart():
    # what the issue saw: half a step (the default) cannot hold +-2 ms; the jam's fault does not clear
    profile = x_axis()
    events, daemon = run(profile, as_a_loaded_gateway(drive_frames(profile, [JAM], counter=False)))
    assert daemon.engine.pipeline.drives[0].assembler.lost > 0  # none was lost
    raised = {k for k, tr, _ in events if tr is Transition.RAISE}
    assert any([tr for k, tr, _ in events if k is kind][-1] is Transition.RAISE for kind in raised)


def test_a_lost_step_is_told_by_the_counter_and_judged_no_further():
    profile = x_axis()
    frames = drive_frames(profile, seconds=1.0)
    lost_at = START + 0.5
    kept = [(t, m) for t, m in frames if abs(t - lost_at) > T / 2]  # the SYNC and both TPDOs of one step
    events, daemon = run(profile, as_a_loaded_gateway(kept))
    assembler = daemon.engine.pipeline.drives[0].assembler
    assert events == [] and assembler.lost == 1 and assembler.incomplete == 0
    assert daemon.engine.drives()[0].lost_steps == 1  # what replay's report shows


def test_a_daemon_that_starts_while_the_drives_talk_under_load_raises_nothing():
    # What the demo met at its start: its player stamps each frame with its schedule, falls behind it
    # on a loaded CPU (here by up to 120 ms within the first second) and stalls now and then (80 ms,
    # then sends what fell due at once), and the daemon's process is starved with it.  The daemon
    # joins the drives' talk in the middle of a step.  Before: "the bus is quiet up to now" at every
    # empty read made the lag and the stalls look like silence, and all drives raised "no data".
    profile = x_axis()
    frames = drive_frames(profile, seconds=3.0)[2:]

    def lag(t):
        return 0.12 * min(1.0, (t - START) / 1.0)

    deliveries = []
    for t, msg in frames:
        arrival = t + lag(t)
        for stall in (0.3, 0.9, 1.7):
            h = START + stall
            if h <= t < h + 0.08:
                arrival = h + 0.08 + lag(h)
        deliveries.append((arrival, msg))
    events, daemon = run(profile, deliveries, starved=True)
    assert daemon.bus_used.overran >= 3  # the stalls were met
    assert events == []
    diagnosis = daemon.engine.pipeline.drives[0].diagnosis
    assert diagnosis.last_sample.time > START + 2.99 and diagnosis.steps_judged > 2000


@pytest.mark.parametrize("counter, tolerance, gateway, within", [
    (True, None, on_schedule, 1e-9), (True, None, as_a_loaded_gateway, T),
    (False, 3e-3, as_a_loaded_gateway, 3e-3)], ids=["undisturbed", "sync counter", "tolerance"])
def test_silence_is_still_silence(counter, tolerance, gateway, within):
    # every frame stops for 0.3 s (SYNC too), seen by the daemon's waits alone: "no data" once, when the
    # timeout ran out after the last step (0.399 s + 50 ms), and cleared by the first step after (0.700 s).
    # The counter tells that step's number; without it, the stamps only to their jitter (the tolerance).
    profile = x_axis(tolerance=tolerance)
    frames = [(t, m) for t, m in drive_frames(profile, seconds=1.0, counter=counter)
              if not START + 0.4 <= t < START + 0.7]
    events, _ = run(profile, gateway(frames))
    assert [(k, tr) for k, tr, _ in events] == [(FaultKind.NO_DATA, Transition.RAISE),
                                                 (FaultKind.NO_DATA, Transition.CLEAR)]
    assert abs(events[0][2] - (START + 0.449)) <= min(within, T)
    assert abs(events[1][2] - (START + 0.700)) <= within


EVERY_KIND = ("jam:5Nm@1s-2s", "speed-sensor:gain:x1.1@3s-4s", "current-sensor:offset:15A@4.5s-5s")
SILENT = (5.5, 5.7)  # s: the drive's TPDOs are missing, its SYNC goes on


@pytest.mark.parametrize("counter, tolerance", [(True, None), (False, 3e-3)], ids=["sync counter", "tolerance"])
def test_jitter_and_batches_change_no_verdict_of_a_log_of_every_drive_fault(counter, tolerance):
    # eq. 19 (the jam), the measuring system (a speed reading 10 % high), a limit (a current reading 15 A
    # over), no data (the TPDOs stop while SYNC goes on), and the causes the detectors name on the way
    profile = x_axis(tolerance=tolerance)
    frames = [(t, m) for t, m in drive_frames(profile, EVERY_KIND, seconds=7.0, counter=counter)
              if not (START + SILENT[0] <= t < START + SILENT[1] and m.arbitration_id != 0x080)]
    reference, _ = run(profile, on_schedule(frames))
    raised = {k for k, tr, _ in reference if tr is Transition.RAISE}
    kinds = {FaultKind.UNIDENTIFIABLE, FaultKind.MEASURING_SYSTEM, FaultKind.LIMIT_EXCEEDED, FaultKind.NO_DATA}
    assert kinds <= raised
    disturbed, daemon = run(profile, as_a_loaded_gateway(frames))
    assert_same_verdicts(reference, disturbed)
    assert daemon.engine.pipeline.drives[0].assembler.lost == 0
    # "no data" raised once, 50 ms after the last step before the silence, and cleared by the first after
    no_data = [(tr, t) for k, tr, t in disturbed if k is FaultKind.NO_DATA]
    assert [tr for tr, _ in no_data] == [Transition.RAISE, Transition.CLEAR]
    assert abs(no_data[0][1] - (START + SILENT[0] - T + 0.05)) <= T and abs(no_data[1][1] - (START + SILENT[1])) <= T
    # the faults of the drive's state (kinds 1-6) all cleared after their fault ended; the causes named
    # (kinds 7-14) as in the undisturbed run (their clear is the detectors' matter, not the timing's)
    for kind in raised:
        if kind <= FaultKind.RESIDUAL:
            assert [tr for k, tr, _ in disturbed if k is kind][-1] is Transition.CLEAR, kind
