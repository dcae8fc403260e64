"""The daemon as a Sparkplug B edge node: its own thread, a bounded queue, a bounded store.

The daemon's loop hands over status snapshots and fault events with
:meth:`EdgeNode.offer_snapshot` and :meth:`EdgeNode.on_fault` (the event
engine's observer, engine.py), which never block: a full queue drops the item and counts it.  Everything MQTT
happens in the publisher's thread, with paho-mqtt's client driven by hand
(``loop()``), one fresh client per connection, so that each CONNECT carries
the NDEATH of its own bdSeq as its will:

- connected: NBIRTH (bdSeq, ``Node Control/Rebirth``, the node's metrics),
  a DBIRTH per drive with every metric and its type, then DDATA of what
  changed, at most ``rate`` a second per drive; a raise or clear goes at
  once, stamped with the time it happened; a silent drive
  ("no data") gets DDEATH, and DBIRTH when it speaks again; an NCMD
  ``Node Control/Rebirth`` repeats the births; nothing else is accepted
  (no DCMD is subscribed, any other NCMD metric is counted and ignored).
- broker away, or refusing us: fault events go to a bounded store (the
  oldest dropped and counted when full), and a reconnect follows with
  backoff; on return, after the births, the stored events go out in order,
  marked historical.  Values are not stored: the births make them current.
  Every message is QoS 0, as the specification requires of births and
  data (QoS 1 for the events would also let the broker reorder them
  against the QoS 0 values, and seq with them): an event sent into a link
  that is dead but not yet known to be (a cut cable, until the keepalive
  notices, at most 1.5 x ``KEEPALIVE``) is lost; a broker that stops or
  restarts closes the link and loses none.
- the link backed up (a broker that stops reading): values that would be
  sent are counted as dropped, never queued without bound.
- stop: NDEATH by hand (a clean DISCONNECT sends no will), then DISCONNECT.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import paho.mqtt.client as mqtt

from ..core.decision import FaultKind, Transition
from ..core.diagnosis import FaultEvent
from ..drivestate import DriveView
from ..engine import Observer
from ..status import DriveStatus, Snapshot
from . import payload
from .payload import BDSEQ, REBIRTH, SEQ_MODULO, Metric, milliseconds
from .settings import MqttSettings

log = logging.getLogger(__name__)

QUEUE_SIZE = 1000  # items between the daemon's loop and the publisher (about 4 min of snapshots)
STORE_SIZE = 10_000  # fault events kept while the broker is away
BACKOFF = (0.5, 1.0, 2.0, 5.0, 10.0, 30.0)  # s between connection attempts, then 30 s
CONNACK_TIMEOUT = 10.0  # s from CONNECT to CONNACK before the attempt counts as failed
KEEPALIVE = 10  # s; paho sends PINGREQ and drops a link that stays silent for 1.5 x this
SEND_BUFFER = 32 * 1024  # bytes the kernel may hold unsent: a broker that stops reading shows in seconds
LOOP_WAIT = 0.02  # s the thread waits for the network or for the queue: what "at once" costs
STOP_FLUSH = 2.0  # s the stop waits for NDEATH to leave


@dataclass
class PublisherCounts:
    """What the publisher did; published as the node's ``mqtt/...`` metrics and shown in the live view."""

    published: int = 0  # messages handed to the broker
    dropped_queue_full: int = 0  # items the daemon's loop could not hand over (publisher behind)
    dropped_values: int = 0  # DDATA not sent: the link was backed up or the broker away
    events_stored: int = 0  # fault events kept while the broker was away
    events_lost: int = 0  # kept events dropped, oldest first, from a full store
    events_historical: int = 0  # kept events published on return, marked historical
    connections: int = 0  # CONNACKs accepted
    commands_ignored: int = 0  # NCMD metrics other than a rebirth request


@dataclass(frozen=True)
class _FaultRecord:
    drive: str
    kind: FaultKind
    raised: bool
    value: float
    time: float  # when it happened (wall clock)
    historical: bool = False


@dataclass
class _Device:
    born: bool = False
    sent: dict[str, Metric] = field(default_factory=dict)  # what the broker last heard of each metric
    last_data: float = -1e18
    fault_metrics: dict[FaultKind, float] = field(default_factory=dict)
    pending: list[_FaultRecord] = field(default_factory=list)  # events waiting for its DBIRTH


class EdgeNode(Observer):
    """Publishes the daemon's snapshots and fault events to one broker, in its own thread.

    An observer of the event engine for the fault events; the snapshots come from the daemon's
    ``on_snapshot`` hook, a few a second.
    """

    def __init__(self, settings: MqttSettings, version: str, *, queue_size: int = QUEUE_SIZE,
                 store_size: int = STORE_SIZE, backoff: tuple[float, ...] = BACKOFF,
                 clock: Callable[[], float] = time.time, client_id: str | None = None):
        self.settings = settings
        self.version = version
        self.clock = clock
        self.backoff = backoff
        self.client_id = client_id or f"dcdiag-{settings.group}-{settings.node}"
        self.counts = PublisherCounts()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._store: deque[_FaultRecord] = deque()
        self._store_size = store_size
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mqtt", daemon=True)
        self._client: mqtt.Client | None = None
        self._connected = False
        self._connect_started = 0.0
        self._next_attempt = 0.0
        self._attempt = 0
        self._bdseq = -1  # the first CONNECT carries bdSeq 0
        self._seq = 0
        self._latest: Snapshot | None = None
        self._node_sent: dict[str, Metric] = {}
        self._node_last_data = -1e18
        self._devices: dict[str, _Device] = {}
        self._said: str | None = None  # the last connection problem said in the journal

    # -- the daemon's side: never blocks -------------------------------------

    def offer_snapshot(self, snapshot: Snapshot) -> None:
        self._offer(("snapshot", snapshot))

    def offer_event(self, drive: str, event: FaultEvent, now: float) -> None:
        """A raise or clear of ``drive`` at ``now`` (wall clock)."""
        self._offer(("event", _FaultRecord(drive, event.kind, event.transition is Transition.RAISE,
                                           event.value, now)))

    def on_fault(self, drive: DriveView, event: FaultEvent, now: float) -> None:
        """The event engine's sink (engine.Observer): every raise and clear, handed over without waiting."""
        self.offer_event(drive.name, event, now)

    def _offer(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.counts.dropped_queue_full += 1

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = STOP_FLUSH) -> None:
        self._stop.set()
        self._thread.join(timeout + 1.0)

    def counts_dict(self) -> dict[str, int]:
        return asdict(self.counts)

    # -- the publisher's thread ---------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._step()
        except Exception:  # noqa: BLE001 - the daemon judges on without MQTT; say why once
            log.exception("MQTT publisher stopped by an error; the daemon judges on without it")
        finally:
            self._shutdown()

    def _step(self) -> None:
        now = time.monotonic()
        if self._client is None:
            if self._latest is not None and now >= self._next_attempt:
                self._connect(now)
            wait = LOOP_WAIT
        else:
            if not self._connected and now - self._connect_started > CONNACK_TIMEOUT:
                self._lost(f"no CONNACK within {CONNACK_TIMEOUT:g} s")
                return
            self._client.loop(timeout=LOOP_WAIT)
            wait = 0.0
        self._drain(wait)

    def _drain(self, wait: float) -> None:
        try:
            item = self._queue.get(timeout=wait) if wait else self._queue.get_nowait()
        except queue.Empty:
            return
        latest = None
        while True:
            kind, value = item
            if kind == "event":
                if latest is not None:  # keep the order: values before the event they preceded
                    self._on_snapshot(latest)
                    latest = None
                self._on_event(value)
            else:
                latest = value  # a newer snapshot supersedes an older one
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        if latest is not None:
            self._on_snapshot(latest)

    # -- connection ----------------------------------------------------------

    def _connect(self, now: float) -> None:
        s = self.settings
        self._bdseq = (self._bdseq + 1) % SEQ_MODULO
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=self.client_id,
                             protocol=mqtt.MQTTv311, clean_session=True)
        if s.username is not None:
            client.username_pw_set(s.username, s.password)
        if s.tls:
            client.tls_set(ca_certs=s.ca_file)
        client.will_set(payload.topic(s.group, "NDEATH", s.node), self._ndeath(), qos=1, retain=False)
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        client.on_socket_open = _bound_send_buffer
        self._connect_started = now
        try:
            client.connect(s.host, s.port, keepalive=KEEPALIVE)
        except Exception as err:  # noqa: BLE001 - OSError, ssl.SSLError, a name that does not resolve
            self._client = client
            self._lost(f"cannot connect ({err})")
            return
        self._client = client

    def _ndeath(self) -> bytes:
        return payload.encode([Metric(BDSEQ, payload.UINT64, self._bdseq)], milliseconds(self.clock()), None)

    def _on_connect(self, client, userdata, flags, reason, properties) -> None:
        if reason.is_failure:
            self._lost(f"refused the connection: {reason}")
            return
        self._connected = True
        self._attempt = 0
        self.counts.connections += 1
        if self._said is not None:
            log.warning("MQTT %s: connected again (bdSeq %d)", self.settings.describe(), self._bdseq)
            self._said = None
        s = self.settings
        client.subscribe(payload.topic(s.group, "NCMD", s.node), qos=1)
        self._births()
        stored, self._store = list(self._store), deque()
        for record in stored:
            self._publish_event(record)

    def _on_disconnect(self, client, userdata, flags, reason, properties) -> None:
        if self._client is client and not self._stop.is_set():
            self._lost(f"connection lost ({reason})")

    def _lost(self, why: str) -> None:
        """Drop this client; retry after the next backoff step."""
        client, self._client = self._client, None
        self._connected = False
        if client is not None:
            client.on_disconnect = None
            try:
                client.disconnect()  # closes the socket; paho's out queue goes with the client
            except Exception as err:  # noqa: BLE001
                log.debug("closing the MQTT client: %s", err)
        for device in self._devices.values():
            device.born = False
        delay = self.backoff[min(self._attempt, len(self.backoff) - 1)]
        self._attempt += 1
        self._next_attempt = time.monotonic() + delay
        if why != self._said:  # one journal line per kind of trouble, not one per attempt
            self._said = why
            log.warning("MQTT %s: %s; fault events are kept (%d so far) and sent on return; "
                        "retrying with backoff up to %g s", self.settings.describe(), why, len(self._store),
                        self.backoff[-1])

    # -- births and deaths ------------------------------------------------------

    def _births(self) -> None:
        """NBIRTH (seq 0) and a DBIRTH per drive that speaks: after CONNACK, or on a rebirth request."""
        snapshot = self._latest
        self._seq = 0
        metrics = self._node_metrics(snapshot)
        birth = [Metric(BDSEQ, payload.UINT64, self._bdseq), Metric(REBIRTH, payload.BOOLEAN, False),
                 *metrics.values()]
        self._send("NBIRTH", None, birth, qos=0)
        self._node_sent = metrics
        self._node_last_data = time.monotonic()
        for device in self._devices.values():
            device.born = False
        self._on_snapshot(snapshot)

    def _device_birth(self, name: str, device: _Device, metrics: dict[str, Metric]) -> None:
        self._send("DBIRTH", name, list(metrics.values()), qos=0)
        device.born = True
        device.sent = metrics
        device.last_data = time.monotonic()
        pending, device.pending = device.pending, []
        for record in pending:
            self._publish_event(record)

    # -- snapshots: values at a bounded rate -------------------------------------

    def _node_metrics(self, snapshot: Snapshot) -> dict[str, Metric]:
        return payload.node_metrics(replace(snapshot, publisher=self.counts_dict()), self.version)

    def _on_snapshot(self, snapshot: Snapshot) -> None:
        self._latest = snapshot
        if not self._connected:
            return
        now = time.monotonic()
        interval = 1.0 / self.settings.rate
        if now - self._node_last_data >= interval:
            self._send_changes(None, self._node_metrics(snapshot), self._node_sent)
            self._node_last_data = now
        names = set()
        for drive in snapshot.drives:
            names.add(drive.name)
            self._on_drive(drive, now, interval)
        for name in [n for n in self._devices if n not in names]:  # a reload removed it
            if self._devices.pop(name).born:
                self._send("DDEATH", name, [], qos=0)

    def _on_drive(self, drive: DriveStatus, now: float, interval: float) -> None:
        device = self._devices.setdefault(drive.name, _Device())
        if drive.state == "no data":
            if device.born:
                self._send("DDEATH", drive.name, [], qos=0)
                device.born = False
            return
        if device.born and now - device.last_data < interval:
            # its values go at most ``rate`` a second: made then, from the snapshot of then, not from each of
            # the daemon's (four a second); new metrics (a reload) are born then too
            return
        metrics = payload.drive_metrics(drive, device.fault_metrics)
        signature = {n: m.datatype for n, m in metrics.items()}
        if not device.born or signature != {n: m.datatype for n, m in device.sent.items()}:
            self._device_birth(drive.name, device, metrics)  # first, back from silence, or new metrics
        else:
            self._send_changes(drive.name, metrics, device.sent)
            device.last_data = now

    def _send_changes(self, device: str | None, metrics: dict[str, Metric], sent: dict[str, Metric]) -> None:
        changed = [m for name, m in metrics.items() if not m.same_value(sent.get(name))]
        if not changed:
            return
        if self._client is None or self._client.want_write():
            self.counts.dropped_values += 1  # the broker does not keep up: these values are skipped
            return
        self._send("NDATA" if device is None else "DDATA", device, changed, qos=0)
        sent.update({m.name: m for m in changed})

    # -- fault events: at once, or kept -----------------------------------------

    def _on_event(self, record: _FaultRecord) -> None:
        device = self._devices.setdefault(record.drive, _Device())
        device.fault_metrics[record.kind] = record.value
        if not self._connected:
            self._keep(record)
        elif not device.born:
            device.pending.append(record)
        else:
            self._publish_event(record)

    def _keep(self, record: _FaultRecord) -> None:
        self.counts.events_stored += 1
        if len(self._store) >= self._store_size:
            self._store.popleft()
            self.counts.events_lost += 1
        self._store.append(replace(record, historical=True))

    def _publish_event(self, record: _FaultRecord) -> None:
        device = self._devices.setdefault(record.drive, _Device())
        if not device.born:
            device.pending.append(record)
            return
        metrics = payload.fault_change(record.kind, record.raised, record.value, time=record.time,
                                       historical=record.historical)
        self._send("DDATA", record.drive, metrics, qos=0)
        if record.historical:
            self.counts.events_historical += 1
        else:  # a historical value does not update the live one; the live one is the birth's
            device.sent.update({m.name: Metric(m.name, m.datatype, m.value) for m in metrics})

    # -- commands ---------------------------------------------------------------

    def _on_message(self, client, userdata, message) -> None:
        try:
            decoded = payload.decode(message.payload)
        except ValueError:
            self.counts.commands_ignored += 1
            return
        rebirth = False
        for m in decoded.metrics:
            if m.name == REBIRTH and m.value is True:
                rebirth = True
            else:
                self.counts.commands_ignored += 1
        if rebirth:
            log.info("MQTT: rebirth requested; publishing NBIRTH and DBIRTHs")
            self._births()

    # -- sending ------------------------------------------------------------------

    def _send(self, message_type: str, device: str | None, metrics: list[Metric], qos: int) -> int | None:
        s = self.settings
        seq, self._seq = self._seq, (self._seq + 1) % SEQ_MODULO
        data = payload.encode(metrics, milliseconds(self.clock()), seq)
        info = self._client.publish(payload.topic(s.group, message_type, s.node, device), data, qos=qos)
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            return None
        self.counts.published += 1
        return info.mid

    def _shutdown(self) -> None:
        client = self._client
        if client is None:
            return
        if self._connected:
            s = self.settings
            info = client.publish(payload.topic(s.group, "NDEATH", s.node), self._ndeath(), qos=1)
            deadline = time.monotonic() + STOP_FLUSH
            while not info.is_published() and time.monotonic() < deadline:
                client.loop(timeout=LOOP_WAIT)
        client.on_disconnect = None
        client.disconnect()
        client.loop(timeout=LOOP_WAIT)
        self._client = None


def _bound_send_buffer(client, userdata, sock) -> None:
    """Keep the kernel's send buffer small: beyond it paho holds the packet and ``want_write()`` says so."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
