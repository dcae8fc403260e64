"""The fleet monitor's side: what a group's edge nodes publish, read back into one snapshot per gateway.

A read-only Sparkplug subscriber: it subscribes to ``spBv1.0/GROUP/#`` (or
every group) and publishes nothing, not even a rebirth request; a monitor
started after a gateway's births shows each metric of it once it changes,
and the rest at its next birth (a reconnect, a rebirth another host asked
for).  The metrics are read back into the daemon's own
:class:`~dcdiag_daemon.status.Snapshot` (their names are its fields, see
payload.py), so the live view draws a gateway as the daemon draws itself.
Fault raises and clears become event lines, historical ones marked so.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, replace

from ..errors import DcdiagError
from ..status import SPARK_POINTS, DriveStatus, EventLine, Snapshot
from . import payload
from .payload import FAULT_PREFIX, NAMESPACE, Metric
from .settings import MqttSettings

EVENT_LINES = 12


@dataclass
class _Device:
    metrics: dict[str, object] = field(default_factory=dict)
    alive: bool = True
    spark: deque = field(default_factory=lambda: deque(maxlen=SPARK_POINTS))


@dataclass
class Gateway:
    """One edge node as heard: its metrics, its drives, its recent events."""

    group: str
    node: str
    online: bool = False
    bdseq: int | None = None
    last_seq: int | None = None
    seq_gaps: int = 0  # messages missed, as their sequence numbers tell
    time: float = math.nan  # the last payload's timestamp (s)
    metrics: dict[str, object] = field(default_factory=dict)
    devices: dict[str, _Device] = field(default_factory=dict)
    events: deque = field(default_factory=lambda: deque(maxlen=EVENT_LINES))

    @property
    def name(self) -> str:
        return f"{self.group}/{self.node}"


class Fleet:
    """Every gateway heard, fed one MQTT message at a time by :meth:`on_message`."""

    def __init__(self, clock: Callable[[], float] = time.time):
        self.clock = clock
        self.gateways: dict[tuple[str, str], Gateway] = {}
        self.unreadable = 0  # messages on spBv1.0/ that are no Sparkplug B payload of ours

    def on_message(self, topic: str, data: bytes) -> None:
        parts = topic.split("/")
        if len(parts) < 4 or parts[0] != NAMESPACE or parts[2] in ("NCMD", "DCMD"):
            return  # STATE of host applications, commands: nothing a gateway said
        group, kind, node = parts[1], parts[2], parts[3]
        device = parts[4] if len(parts) > 4 else None
        try:
            decoded = payload.decode(data)
        except ValueError:
            self.unreadable += 1
            return
        gateway = self.gateways.setdefault((group, node), Gateway(group, node))
        if kind == "NDEATH":
            bdseq = _value(decoded.metrics, payload.BDSEQ)
            if gateway.bdseq is None or bdseq == gateway.bdseq:  # an older connection's will is no death
                gateway.online = False
                self._event(gateway, 4, "gateway offline (NDEATH)")
            return
        if decoded.seq is not None:
            ahead = None if gateway.last_seq is None else (decoded.seq - gateway.last_seq) % payload.SEQ_MODULO
            if kind != "NBIRTH" and ahead is not None and 0 < ahead < payload.SEQ_MODULO // 2:
                gateway.seq_gaps += ahead - 1  # behind would be a late message, not a gap
            gateway.last_seq = decoded.seq
        if decoded.timestamp is not None:
            gateway.time = decoded.timestamp / 1000.0
        if kind == "NBIRTH":
            gateway.online = True
            gateway.bdseq = _value(decoded.metrics, payload.BDSEQ)
            gateway.metrics = {}
            self._event(gateway, 6, f"gateway online (NBIRTH, bdSeq {gateway.bdseq})")
        if kind in ("NBIRTH", "NDATA"):
            gateway.online = True
            gateway.metrics.update((m.name, m.value) for m in decoded.metrics)
        elif device is not None:
            self._on_device(gateway, kind, device, decoded.metrics)

    def _on_device(self, gateway: Gateway, kind: str, name: str, metrics: tuple[Metric, ...]) -> None:
        device = gateway.devices.setdefault(name, _Device())
        if kind == "DDEATH":
            device.alive = False
            device.metrics["state"] = "no data"
            return
        if kind == "DBIRTH":
            device.alive = True
            device.metrics = {}
        for m in metrics:
            if m.name.startswith(FAULT_PREFIX) and m.name.count("/") == 1 and (kind == "DDATA"):
                verb = "RAISE" if m.value else "CLEAR"
                when = m.timestamp / 1000.0 if m.timestamp is not None else gateway.time
                label = m.name[len(FAULT_PREFIX):]
                self._event(gateway, 3 if m.value else 5,
                            f"{verb} {name} {label}{' (historical)' if m.historical else ''}", when)
            if not m.historical:  # a historical value is history, not the drive's state now
                device.metrics[m.name] = m.value
        if "value" in device.metrics and any(m.name == "value" for m in metrics):
            device.spark.append(_float(device.metrics["value"]))

    def _event(self, gateway: Gateway, priority: int, text: str, when: float | None = None) -> None:
        gateway.events.append(EventLine(self.clock() if when is None else when, priority, text))

    def snapshots(self) -> list[tuple[Gateway, Snapshot]]:
        """One snapshot per gateway, by group and node id."""
        return [(g, snapshot_of(g)) for _, g in sorted(self.gateways.items())]

    def drive_count(self) -> int:
        return sum(len(g.devices) for g in self.gateways.values())


def _value(metrics: tuple[Metric, ...], name: str):
    return next((m.value for m in metrics if m.name == name), None)


def _float(value: object) -> float:
    return float(value) if isinstance(value, (int, float)) else math.nan


def _rebuild(cls, metrics: dict[str, object], **given):
    """An instance of the snapshot dataclass ``cls`` from metrics named by its fields (payload.py)."""
    values = dict(given)
    for f in fields(cls):
        if f.name in values:
            continue
        kind = str(f.type)
        if kind.startswith("dict"):
            prefix = f.name + "/"
            values[f.name] = {n[len(prefix):]: v for n, v in metrics.items() if n.startswith(prefix)}
        elif kind.startswith("tuple"):
            text = metrics.get(f.name)
            values[f.name] = tuple(text.split(", ")) if isinstance(text, str) and text else ()
        elif f.name.endswith("_time"):
            stamp = metrics.get(f.name)
            values[f.name] = stamp / 1000.0 if isinstance(stamp, int) else None
        elif kind == "float":
            values[f.name] = _float(metrics.get(f.name))
        elif kind == "int":
            got = metrics.get(f.name)
            values[f.name] = got if isinstance(got, int) else 0
        elif kind == "str":
            got = metrics.get(f.name)
            values[f.name] = got if isinstance(got, str) else ("" if f.default is MISSING else f.default)
    return cls(**values)


def snapshot_of(gateway: Gateway) -> Snapshot:
    drives = tuple(_rebuild(DriveStatus, d.metrics, name=name, spark=tuple(d.spark))
                   for name, d in gateway.devices.items())  # in the order of their births: the daemon's
    snapshot = _rebuild(Snapshot, gateway.metrics, time=gateway.time, drives=drives,
                        events=tuple(gateway.events))
    if not gateway.online:
        snapshot = replace(snapshot, bus_state="offline")
    return snapshot


class FleetConnectionError(DcdiagError):
    """The fleet monitor cannot subscribe at the broker; the message says where and why."""


CONNECT_TIMEOUT = 10.0  # s for the broker to accept the monitor


class FleetSubscriber:
    """A :class:`Fleet` fed by a paho client in paho's own thread; read it with :meth:`sections`."""

    def __init__(self, settings: MqttSettings, group: str | None = None):
        import paho.mqtt.client as mqtt

        self.settings = settings
        self.fleet = Fleet()
        self.lock = threading.Lock()
        self.topic = f"{NAMESPACE}/{group or '+'}/#"
        self._refused: str | None = None
        self._connected = threading.Event()
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"dcdiag-monitor-{os.getpid()}",
                             protocol=mqtt.MQTTv311, clean_session=True)
        if settings.username is not None:
            client.username_pw_set(settings.username, settings.password)
        if settings.tls:
            client.tls_set(ca_certs=settings.ca_file)
        client.on_connect = self._on_connect
        client.on_message = self._on_message
        client.reconnect_delay_set(0.5, 30)
        self.client = client

    def _on_connect(self, client, userdata, flags, reason, properties) -> None:
        if reason.is_failure:
            self._refused = str(reason)
        else:
            client.subscribe(self.topic, qos=1)
        self._connected.set()

    def _on_message(self, client, userdata, message) -> None:
        with self.lock:
            self.fleet.on_message(message.topic, message.payload)

    def start(self) -> None:
        where = self.settings.describe()
        try:
            self.client.connect(self.settings.host, self.settings.port)
        except Exception as err:  # noqa: BLE001 - OSError, ssl.SSLError, a name that does not resolve
            raise FleetConnectionError(f"cannot connect to the broker at {where}: {err}") from err
        self.client.loop_start()
        if not self._connected.wait(CONNECT_TIMEOUT):
            self.close()
            raise FleetConnectionError(f"the broker at {where} did not answer within {CONNECT_TIMEOUT:g} s")
        if self._refused is not None:
            self.close()
            raise FleetConnectionError(f"the broker at {where} refused the connection: {self._refused}")

    def sections(self) -> list[tuple[str, Snapshot]]:
        with self.lock:
            return [(g.name + ("" if g.online else " (offline)"), s) for g, s in self.fleet.snapshots()]

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()
