"""The status snapshot (status.py): what the live view, ``monitor``, the journal and sd_notify show.

Frames are encoded with cantools from the shipped DBC; expected values are
computed here by hand from the profile and the paper's formulas.
"""

import json
import math
from dataclasses import asdict

import cantools
import pytest

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent
from dcdiag_daemon.drivestate import view_of
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profile
from dcdiag_daemon.status import Snapshot, StatusTracker, describe_event, summary_line

from .conftest import DRIVES

DBC = cantools.database.load_file(DRIVES / "dcdiag.dbc")
X = load_profile(DRIVES / "x-axis.yaml")  # node 1, T = 1 ms, h = (1 %, 1 %, 0.5 %), gamma 0.452
T0 = 1000.0


def step_frames(k: int, speed: float, planned: float):
    """Step k of the x-axis: SYNC, then TPDO1 and TPDO2 of node 1, as (can_id, data, t)."""
    t = T0 + k * X.step
    tpdo1 = DBC.get_message_by_name("TPDO1").encode({"PositionActual": 0.0, "VelocityActual": speed})
    tpdo2 = DBC.get_message_by_name("TPDO2").encode(
        {"CurrentActual": 1.0, "VelocityDemand": planned, "VoltageActual": 30.0})
    return [(0x080, b"", t), (0x181, tpdo1, t + 20e-6), (0x281, tpdo2, t + 40e-6)]


class Fed:
    """A pipeline of the x-axis fed (speed, planned) steps, then one SYNC that closes the last; and a tracker."""

    def __init__(self, steps, bitrate=500_000):
        self.pipeline = Pipeline([X], T0)
        self.tracker = StatusTracker(1, "vcan0", bitrate, T0)
        self.events = []
        for k, (speed, planned) in enumerate(steps):
            for can_id, data, t in step_frames(k, speed, planned):
                self.events += self.pipeline.on_frame(can_id, data, t)
        self.pipeline.on_frame(0x080, b"", T0 + len(steps) * X.step)

    def views(self):
        return tuple(view_of(d, i) for i, d in enumerate(self.pipeline.drives))

    def snapshot(self, now, alarms=None):
        return self.tracker.snapshot(now, asdict(self.pipeline.counts), self.views(), alarms or {})

    def sample(self, now):
        self.tracker.sample(now, self.pipeline.counts.received, self.views())

    def fault_event(self, now):
        _, event = self.events[0]
        return self.tracker.fault_event(self.views()[0], event, now)


def eq19_value(w: float, w_star: float) -> float:
    """det(A~)^3 * prod(1 - h_i), eq. 19 with eq. 22-23, by hand for the x-axis."""
    m, t = X.motor, X.step
    det_a = (1 - t * m.R / m.L) * (2 - t * m.kfr / m.J - w_star / w) + t * t * m.kE * m.kM / (m.L * m.J)
    return det_a**3 * (1 - 0.01) * (1 - 0.01) * (1 - 0.005)


def test_a_drive_before_its_first_step_is_waiting():
    (drive,) = Fed([]).snapshot(T0).drives
    assert (drive.name, drive.node_id, drive.state) == ("x-axis", 1, "waiting")
    assert math.isnan(drive.speed) and math.isnan(drive.value) and drive.steps_judged == 0


def test_a_cruising_drive_shows_its_last_step_and_its_eq19_value():
    fed = Fed([(100.0, 100.0), (100.0, 105.0)])
    assert fed.events == []
    (drive,) = fed.snapshot(T0 + 1.0, {"sent": 0}).drives
    assert drive.state == "ok" and drive.steps_judged == 2
    assert (drive.speed, drive.planned_speed, drive.current, drive.voltage) == (100.0, 105.0, 1.0, 30.0)
    assert drive.value == pytest.approx(eq19_value(100.0, 105.0), rel=1e-9)
    assert drive.det_a**3 * 0.99 * 0.99 * 0.995 == pytest.approx(drive.value, rel=1e-9)
    assert drive.margin == pytest.approx(drive.value - 0.452)
    # the least value so far and the window's: the second step asks more than the first
    assert drive.minimum == drive.window_min == drive.value < eq19_value(100.0, 100.0)


def test_a_drive_commanded_at_rest_is_at_rest_and_not_judged():
    (drive,) = Fed([(0.0, 0.0)] * 3).snapshot(T0 + 1.0).drives
    assert drive.state == "at rest" and drive.steps_judged == 0
    assert math.isnan(drive.value) and math.isnan(drive.det_a) and math.isnan(drive.minimum)


def test_a_stalled_drive_raises_and_shows_the_fault():
    # commanded to 100 rad/s, not moving: 10 stalled steps of the default 10 of 20 raise unidentifiable
    fed = Fed([(100.0, 100.0)] + [(0.0, 100.0)] * 10)
    assert [(e.kind, e.transition) for _, e in fed.events] == [(FaultKind.UNIDENTIFIABLE, Transition.RAISE)]
    line = fed.fault_event(T0 + 2.0)
    snapshot = fed.snapshot(T0 + 2.0, {"sent": 1})
    (drive,) = snapshot.drives
    assert drive.state == "fault" and drive.active == ("unidentifiable",)
    assert drive.value == -math.inf and math.isnan(drive.det_a)
    assert (drive.last_fault, drive.last_fault_time) == ("unidentifiable", T0 + 2.0)
    assert line.text == "RAISE x-axis (node 1) unidentifiable: eq. 19 value -inf <= gamma 0.452"
    assert snapshot.events == (line,)


def test_rates_and_bus_load_over_a_second():
    fed = Fed([(100.0, 100.0)] * 5)  # 5 steps of 3 frames and one SYNC: 16 frames
    fed.sample(T0 + 0.5)  # under a second: no rate yet
    assert fed.tracker.frames_per_s == 0.0
    fed.sample(T0 + 2.0)
    snapshot = fed.snapshot(T0 + 2.0)
    assert snapshot.frames_per_s == pytest.approx(16 / 2.0)
    # 118 bits a frame (can.md) at 500 kbit/s
    assert snapshot.load_percent == pytest.approx(100 * 8.0 * 118 / 500_000)
    assert snapshot.drives[0].steps_per_s == pytest.approx(5 / 2.0)
    assert snapshot.frames["received"] == 16
    assert math.isnan(Fed([], bitrate=None).snapshot(T0).load_percent)  # bitrate unknown


@pytest.mark.parametrize("kind, transition, value, text, priority", [
    (FaultKind.UNIDENTIFIABLE, Transition.RAISE, 0.31234, "RAISE x-axis (node 1) unidentifiable: "
     "eq. 19 value 0.3123 <= gamma 0.452", 3),
    (FaultKind.LIMIT_EXCEEDED, Transition.RAISE, 1.234, "RAISE x-axis (node 1) limit_exceeded: "
     "1.23 x its technical limit", 3),
    (FaultKind.NO_DATA, Transition.RAISE, 0.0512, "RAISE x-axis (node 1) no_data: no complete step for 0.05 s", 3),
    (FaultKind.MEASURING_SYSTEM, Transition.RAISE, 4.5, "RAISE x-axis (node 1) measuring_system: metric 4.5", 3),
    (FaultKind.UNIDENTIFIABLE, Transition.CLEAR, 0.6, "CLEAR x-axis (node 1) unidentifiable", 5),
])
def test_each_event_is_described_with_its_syslog_priority(kind, transition, value, text, priority):
    assert describe_event(X, FaultEvent(T0, kind, transition, value)) == (priority, text)


def test_the_summary_line_names_the_bus_the_drives_and_the_faults():
    snapshot = Fed([(100.0, 100.0)] + [(0.0, 100.0)] * 10).snapshot(T0 + 1.0, {"sent": 1})
    assert summary_line(snapshot) == ("bus vcan0 opening; 1 drives; 11 steps judged; 0 frames/s; 1 alarms sent; "
                                      "faults: x-axis:unidentifiable")
    assert summary_line(Fed([(100.0, 100.0)]).snapshot(T0 + 1.0)).endswith("0 alarms sent; faults: none")


def test_a_snapshot_survives_json_and_back():
    fed = Fed([(100.0, 100.0)] + [(0.0, 100.0)] * 10)
    fed.fault_event(T0 + 2.0)
    fed.sample(T0 + 2.0)
    snapshot = fed.snapshot(T0 + 2.0, {"sent": 1})
    # the socket's lines are Python's JSON, -inf and nan included (status_socket.py)
    again = Snapshot.from_dict(json.loads(json.dumps(snapshot.to_dict())))
    assert json.dumps(again.to_dict()) == json.dumps(snapshot.to_dict())
    assert again.drives[0].active == ("unidentifiable",) and again.events[0].priority == 3
