"""A step of the wall clock, either way, changes no verdict and stops no periodic work (issue 14 item 1).

The daemon runs on a fake monotonic clock; the frames are stamped, as the
kernel stamps them, on a fake wall clock that is set an hour back and then
an hour ahead while the drive runs; later the drive falls silent for a
second.  Before the fix the loop timed its periodic work on the wall clock:
after the step back the watchdog pings and the status stopped, and the
silence was never reported; the step ahead raised a false "no data".
"""

import can
import cantools

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.daemon import Daemon, DaemonOptions, Hooks
from dcdiag_daemon.engine import Callbacks
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
TPDO1, TPDO2 = DB.get_message_by_name("TPDO1"), DB.get_message_by_name("TPDO2")
EPOCH = 1_750_000_000.0  # the wall clock when the monotonic one reads 0
STEPS = {1.0: -3600.0, 1.5: +3600.0}  # monotonic time: the wall clock set back an hour, then ahead
SILENT = (2.0, 3.0)  # the drive's frames stop
END = 3.5


class Clocks:
    def __init__(self):
        self.mono = 0.0
        self.wall_offset = EPOCH
        self.steps = dict(STEPS)

    def monotonic(self):
        return self.mono

    def wall(self):
        return self.mono + self.wall_offset

    def advance(self, t):
        self.mono = max(self.mono, t)
        for at in sorted(self.steps):
            if at <= self.mono:
                self.wall_offset += self.steps.pop(at)


def frames():
    """(monotonic time, id, data) of the x-axis cruising at 100 rad/s, 1 ms steps, but while silent."""
    out = []
    for k in range(int(END * 1000)):
        t = k * 1e-3
        if SILENT[0] <= t < SILENT[1]:
            continue
        out += [(t, 0x080, b""),
                (t + 1e-4, 0x181, TPDO1.encode({"PositionActual": 100.0 * t, "VelocityActual": 100.0})),
                (t + 2e-4, 0x281, TPDO2.encode({"CurrentActual": 1.0, "VelocityDemand": 100.0, "VoltageActual": 30.0}))]
    return out


class SteppedBus:
    """Delivers each frame at its monotonic time, stamped on the wall clock as it is then."""

    def __init__(self, clocks, daemon_ref):
        self.clocks, self.daemon_ref = clocks, daemon_ref
        self.pending = frames()

    def recv(self, timeout=None):
        clocks = self.clocks
        if self.pending and self.pending[0][0] <= clocks.mono + timeout:
            t, can_id, data = self.pending.pop(0)
            clocks.advance(t)
            return can.Message(timestamp=clocks.wall(), arbitration_id=can_id, data=data, is_extended_id=False)
        clocks.advance(clocks.mono + timeout)
        if clocks.mono >= END:
            self.daemon_ref[0].stop_requested.set()
        return None

    def send(self, msg, timeout=None):
        pass

    def set_filters(self, filters):
        pass

    def shutdown(self):
        pass


def test_a_step_of_the_wall_clock_either_way_changes_no_verdict_and_stops_no_periodic_work():
    clocks = Clocks()
    ref = [None]
    ticks, snapshots, faults = [], [], []
    hooks = Hooks(on_tick=lambda now, healthy: ticks.append(now), on_snapshot=lambda snap: snapshots.append(clocks.mono))
    pipeline = Pipeline(load_profiles([DRIVES / "x-axis.yaml"]), clocks.monotonic())
    daemon = Daemon(lambda ids: SteppedBus(clocks, ref), pipeline, "test", None, DaemonOptions(node_id=0x7E), hooks,
                    clock=clocks.monotonic, wall=clocks.wall,
                    observers=[Callbacks(on_fault=lambda drive, event, wall: faults.append((clocks.mono, event, wall)))])
    ref[0] = daemon
    daemon.run()
    # the watchdog's tick never pauses (the loop ticks at least every POLL of 20 ms)...
    assert ticks[-1] >= END - 0.05 and max(b - a for a, b in zip(ticks, ticks[1:])) <= 0.03
    # ... nor the status snapshots, four a second
    assert all(any(w <= t < w + 0.5 for t in snapshots) for w in (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0))
    # one verdict: the real silence, raised after the profile's timeout and cleared when frames came back
    assert [(e.kind, e.transition) for _, e, _ in faults] == [(FaultKind.NO_DATA, Transition.RAISE),
                                                               (FaultKind.NO_DATA, Transition.CLEAR)]
    (raised, event, wall), (cleared, _, _) = faults
    timeout = pipeline.drives[0].diagnosis.timeout
    assert SILENT[0] + timeout <= raised <= SILENT[0] + timeout + 0.03
    assert timeout < event.value <= timeout + 0.03  # the silence as it was, not an hour
    assert SILENT[1] <= cleared <= SILENT[1] + 0.01
    # what is recorded is on the wall clock, as it read then (after both steps: no net change)
    assert abs(wall - (EPOCH + raised)) < 0.01
    assert pipeline.drives[0].diagnosis.steps_judged > 2000
