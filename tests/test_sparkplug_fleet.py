"""The fleet monitor reads back what the edge node publishes: the same snapshot, one section per gateway.

The payloads here are the edge node's own (payload.py); what the test checks is
that a snapshot built by hand (the live view's test values) comes out of the
fleet monitor field for field as it went in, and that a raise, a historical
event and a death show as the daemon's live view would show them.
"""

import io
import math

from rich.console import Console

from dcdiag_daemon.core.decision import FaultKind
from dcdiag_daemon.liveview import FleetView
from dcdiag_daemon.sparkplug import payload
from dcdiag_daemon.sparkplug.fleet import Fleet

from .test_liveview import EIGHT, T, snapshot

PUBLISHER = {"published": 10, "dropped_values": 2}


def births(fleet: Fleet, snap, node="gw1", bdseq=0):
    node_metrics = payload.node_metrics(snap, "0.1.0")
    fleet.on_message(f"spBv1.0/plant/NBIRTH/{node}", payload.encode(
        [payload.Metric(payload.BDSEQ, payload.UINT64, bdseq), *node_metrics.values()], 1000 * int(T), 0))
    for i, d in enumerate(snap.drives, 1):
        fleet.on_message(f"spBv1.0/plant/DBIRTH/{node}/{d.name}", payload.encode(
            payload.drive_metrics(d, {}).values(), 1000 * int(T), i))


def test_a_gateway_comes_back_field_for_field():
    original = snapshot(EIGHT, publisher=PUBLISHER)
    fleet = Fleet(clock=lambda: T)
    births(fleet, original)
    [(gateway, back)] = fleet.snapshots()
    assert gateway.name == "plant/gw1" and gateway.online and gateway.bdseq == 0
    for field in ("bus", "bus_state", "load_percent", "frames_per_s", "frames", "error_frames", "alarms",
                  "errors", "publisher"):
        assert getattr(back, field) == getattr(original, field), field
    assert back.time == T
    for sent, got in zip(original.drives, back.drives):
        for field in ("name", "node_id", "state", "value", "gamma", "window_min", "steps_judged", "active",
                      "not_evaluated", "malformed", "last_fault", "last_fault_time", "detectors"):
            a, b = getattr(sent, field), getattr(got, field)
            if field == "not_evaluated":  # every reason is published from the start, zero or not
                a = {**{k: 0 for k in b}, **a}
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), (sent.name, field)
        assert got.margin == sent.margin or math.isnan(sent.margin)


def test_raise_historical_event_and_death_as_the_live_view_shows_them():
    original = snapshot(EIGHT[:2])
    fleet = Fleet(clock=lambda: T)
    births(fleet, original)
    raise_ = payload.fault_change(FaultKind.UNIDENTIFIABLE, True, 0.01, time=T + 1, historical=False)
    old = payload.fault_change(FaultKind.LIMIT_EXCEEDED, True, 1.3, time=T - 60, historical=True)
    fleet.on_message("spBv1.0/plant/DDATA/gw1/x-axis", payload.encode(raise_ + old, 1000 * int(T + 1), 3))
    fleet.on_message("spBv1.0/plant/DDEATH/gw1/y-axis", payload.encode([], 1000 * int(T + 2), 5))
    [(gateway, back)] = fleet.snapshots()
    x, y = back.drives
    assert x.active == EIGHT[0].active  # the live state is the birth's until the snapshot's DDATA says more
    assert y.state == "no data"
    texts = [e.text for e in back.events]
    assert "RAISE x-axis unidentifiable" in texts and "RAISE x-axis limit_exceeded (historical)" in texts
    assert gateway.seq_gaps == 1  # seq 4 was never heard
    fleet.on_message("spBv1.0/plant/NDEATH/gw1", payload.encode(
        [payload.Metric(payload.BDSEQ, payload.UINT64, 7)], 0, None))
    assert fleet.snapshots()[0][0].online  # the will of another connection (bdSeq 7) is no death of this one
    fleet.on_message("spBv1.0/plant/NDEATH/gw1", payload.encode(
        [payload.Metric(payload.BDSEQ, payload.UINT64, 0)], 0, None))
    assert not fleet.snapshots()[0][0].online
    out = io.StringIO()
    Console(file=out, width=120, color_system=None).print(FleetView(
        [(g.name + " (offline)", s) for g, s in fleet.snapshots()]))
    assert "plant/gw1 (offline)  bus can0" in out.getvalue() and "offline" in out.getvalue()


def test_the_live_view_shows_the_publishers_counts_only_where_mqtt_is_on():
    def text(snap):
        out = io.StringIO()
        Console(file=out, width=120, color_system=None).print(FleetView([("gw", snap)]))
        return out.getvalue()

    on = text(snapshot(EIGHT[:1], publisher={"published": 12, "dropped_values": 3, "dropped_queue_full": 1,
                                             "events_stored": 5, "events_lost": 0, "events_historical": 5}))
    assert "mqtt 12 published; 4 dropped; 5 events kept while away, 0 lost, 5 sent as historical" in on
    assert "mqtt" not in text(snapshot(EIGHT[:1]))


def test_the_fleet_view_says_the_fleet_in_a_line_and_shows_gateways_in_trouble_first():
    calm = snapshot(EIGHT[:1])
    faulty = snapshot((EIGHT[1],))  # y-axis, unidentifiable
    out = io.StringIO()
    Console(file=out, width=120, color_system=None).print(FleetView([("plant/a", calm), ("plant/b", faulty)]))
    text = out.getvalue()
    assert text.splitlines()[0] == ("2 gateways (2 online); 2 drives; 24000 steps judged; "
                                    "faults: plant/b/y-axis:unidentifiable")
    assert text.index("plant/b  bus") < text.index("plant/a  bus")
