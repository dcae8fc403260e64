"""MQTT (issue 19): the per-frame cost with the edge node on, and a fleet of 50 gateways x 8 drives.

Needs Debian's ``mosquitto`` (``.ci/run`` installs it); the broker is started
here on a free loopback port, as tests/test_mqtt.py does.

* per-frame cost: the end-to-end benchmark's capacity trial (the eight
  drives' frames through python-can's virtual bus into the running daemon,
  one core), without MQTT and with an :class:`EdgeNode` fed by the daemon's
  hooks and publishing to the broker, alternated ``ROUNDS`` times.  The
  cost of a frame is the CPU time of the daemon's thread per frame, plus,
  with MQTT, the publisher thread's (``time.thread_time``: waiting for the
  lock or for other processes does not count, so the machine's load moves
  it little); the capacities (frames/s) are printed beside, and move with
  the load.
* fleet: ``GATEWAYS`` edge nodes of ``DRIVES`` drives each in this process
  (threads; their snapshots changing as a running daemon's do, four a
  second, one drive of each raising and clearing a fault every second)
  publishing through the one broker, and the fleet monitor's subscriber
  following them: gateways and drives it sees, messages, sequence gaps,
  and the fault events heard against those sent.  The edge nodes share
  this process's interpreter (one GIL for 50 publishers), which a fleet of
  real gateways does not: a conservative load for the publishers, a real
  one for the broker and the monitor.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import threading
import time
from pathlib import Path

from dcdiag_daemon import __version__
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent
from dcdiag_daemon.daemon import Hooks
from dcdiag_daemon.sparkplug import payload
from dcdiag_daemon.sparkplug.edge import EdgeNode
from dcdiag_daemon.sparkplug.fleet import FleetSubscriber
from dcdiag_daemon.sparkplug.settings import MqttSettings
from dcdiag_daemon.status import DriveStatus, Snapshot

from . import drives, end_to_end
from .common import result

ROUNDS = 3
GATEWAYS, DRIVES = 50, 8
FLEET_SECONDS = 30.0
TARGET_RATIO = 1.10  # the per-frame CPU with MQTT on within 10 % of without


def _broker(directory: Path):
    from tests.mqtt_tools import Broker  # the tests' broker fixture: one way to start mosquitto

    return Broker(directory).start()


class _TimedEdgeNode(EdgeNode):
    """The edge node, with the CPU time its thread took (what MQTT costs beside the receive path)."""

    cpu_seconds = 0.0

    def _run(self) -> None:
        start = time.thread_time()
        try:
            super()._run()
        finally:
            self.cpu_seconds = time.thread_time() - start


def _trial(profiles, frames, edge: EdgeNode | None) -> dict:
    if edge is None:
        return end_to_end.trial(profiles, frames, None)
    hooks = Hooks(on_snapshot=lambda snap: edge.offer_snapshot(dataclasses.replace(snap, publisher=edge.counts_dict())))
    return end_to_end.trial(profiles, frames, None, hooks=hooks, observers=[edge])


def per_frame(broker, quick: bool) -> dict:
    """CPU per frame of the daemon's thread, and of the publisher's with MQTT on; capacities beside them."""
    end_to_end.pin_to_one_cpu()
    profiles = drives.eight_drives()
    frames = list(drives.stream(30_000 if quick else 100_000))
    settings = MqttSettings("127.0.0.1", broker.port, False, "bench", "gateway", 1.0)
    off, on = [], []
    for i in range(1 if quick else ROUNDS):
        for mqtt_on in ((False, True) if i % 2 == 0 else (True, False)):  # alternated: the machine's load drifts
            if not mqtt_on:
                outcome = _trial(profiles, frames, None)
                off.append((outcome["receiver_us"], 0.0, outcome["achieved"]))
                continue
            edge = _TimedEdgeNode(settings, __version__)
            edge.start()
            try:
                outcome = _trial(profiles, frames, edge)
            finally:
                edge.stop()
            on.append((outcome["receiver_us"], 1e6 * edge.cpu_seconds / len(frames), outcome["achieved"]))

    def median(runs, i):
        return statistics.median(r[i] for r in runs)

    cost_off = median(off, 0)
    cost_on = statistics.median(r[0] + r[1] for r in on)
    return {"cpu_us_per_frame_without": round(cost_off, 2),
            "cpu_us_per_frame_with_mqtt": {"daemon_thread": round(median(on, 0), 2),
                                           "publisher_thread": round(median(on, 1), 3),
                                           "total": round(cost_on, 2)},
            "cost_ratio": round(cost_on / cost_off, 3),
            "capacity_frames_per_s_without": round(median(off, 2)),
            "capacity_frames_per_s_with_mqtt": round(median(on, 2)), "rounds": len(off)}


def _drive(name: str, node_id: int, k: int, faulty: bool) -> DriveStatus:
    value = 0.6 + 0.01 * ((k * 7 + node_id) % 13)
    return DriveStatus(
        name=name, node_id=node_id, state="fault" if faulty else "ok", current=1.0 + 0.001 * k, speed=100.0 + k % 50,
        position=float(k), planned_speed=100.0, voltage=48.0, det_a=0.8, value=value, window_min=value,
        gamma=0.5, steps_judged=250 * k, steps_per_s=1000.0, active=("unidentifiable",) if faulty else (),
        not_evaluated={"standstill": k}, malformed={}, spark=(), last_fault="", last_fault_time=None,
        detectors={"unidentifiable": value, "measuring_system": 0.0, "limit_exceeded": 0.5})


def _snapshot(gateway: int, k: int, faulty: bool) -> Snapshot:
    names = [f"axis-{i + 1}" for i in range(DRIVES)]
    return Snapshot(time=time.time(), bus=f"can0 (gateway {gateway})", bus_state="up", load_percent=40.0,
                    frames_per_s=8000.0, frames={"received": 2000 * k, "malformed": 0}, error_frames={},
                    alarms={"sent": k // 4}, errors=0,
                    drives=tuple(_drive(n, i + 1, k, faulty and i == 0) for i, n in enumerate(names)), events=())


def fleet(broker, quick: bool) -> dict:
    gateways = 10 if quick else GATEWAYS
    seconds = 8.0 if quick else FLEET_SECONDS
    subscriber = FleetSubscriber(MqttSettings("127.0.0.1", broker.port, False, "", ""), "plant")
    heard, fault_changes = [], []
    original = subscriber.fleet.on_message

    def counting(topic, data):
        heard.append(topic)
        if "/DDATA/" in topic:
            fault_changes.extend(m.name for m in payload.decode(data).metrics
                                 if m.name.startswith(payload.FAULT_PREFIX) and m.name.count("/") == 1)
        original(topic, data)

    subscriber.fleet.on_message = counting
    subscriber.start()
    edges = [EdgeNode(MqttSettings("127.0.0.1", broker.port, False, "plant", f"gw{g:02d}", 1.0), __version__)
             for g in range(gateways)]
    sent_events = 0
    try:
        for edge in edges:
            edge.start()
        start, k = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            faulty = (k // 4) % 2 == 1  # one drive of each gateway: raised for a second, cleared for a second
            for g, edge in enumerate(edges):
                if k % 4 == 0 and k > 0:
                    transition = Transition.RAISE if faulty else Transition.CLEAR
                    edge.offer_event("axis-1", FaultEvent(time.time(), FaultKind.UNIDENTIFIABLE, transition, 0.1),
                                     time.time())
                    sent_events += 1
                edge.offer_snapshot(_snapshot(g, k, faulty))
            k += 1
            time.sleep(0.25)
        time.sleep(2.0)  # the last messages reach the monitor
        with subscriber.lock:
            snapshots = subscriber.fleet.snapshots()
            gaps = sum(g.seq_gaps for g, _ in snapshots)
    finally:
        for edge in edges:
            edge.stop()
        subscriber.close()
    counts = [e.counts for e in edges]
    return {"gateways": gateways, "drives_per_gateway": DRIVES, "seconds": seconds,
            "gateways_seen": len(snapshots), "drives_seen": sum(len(s.drives) for _, s in snapshots),
            "drives_with_value": sum(1 for _, s in snapshots for d in s.drives if d.value == d.value),
            "messages_heard": len(heard), "messages_per_s": round(len(heard) / seconds),
            "published": sum(c.published for c in counts), "dropped": sum(c.dropped_values + c.dropped_queue_full
                                                                          for c in counts),
            "seq_gaps": gaps, "fault_events_sent": sent_events, "fault_events_heard": len(fault_changes)}


def run(quick: bool) -> dict:
    with tempfile.TemporaryDirectory() as directory:
        broker = _broker(Path(directory))
        try:
            cost = per_frame(broker, quick)
            crowd = fleet(broker, quick)
        finally:
            broker.stop()
    passed = (cost["cost_ratio"] <= TARGET_RATIO and crowd["drives_seen"] == crowd["gateways"] * DRIVES
              and crowd["seq_gaps"] == 0 and crowd["fault_events_heard"] == crowd["fault_events_sent"])
    return result("mqtt", {"per_frame": cost, "fleet": crowd},
                  "CPU per frame with MQTT (daemon and publisher threads) within 10 % of without; "
                  f"the fleet monitor sees all {GATEWAYS} x {DRIVES} drives with no sequence gap", passed, quick)
