"""Sparkplug B topics and payloads of the daemon's status snapshot.

The edge node is the daemon (one gateway, one bus), each drive a device.
The metrics are the snapshot's own fields, named as in
:class:`~dcdiag_daemon.status.DriveStatus` and
:class:`~dcdiag_daemon.status.Snapshot` (``value`` is the eq. 19 value of the
last step, ``margin`` its distance to gamma, ``malformed/short`` one malformed
count, ``detectors/unidentifiable`` one detector's statistic), so a field
added to the snapshot is published without a change here, and the fleet
monitor reads the metrics back into the same snapshot.  Beside them every
drive has ``faults/KIND`` (Boolean, raised or not) and ``faults/KIND/metric``
(the metric of its last raise or clear, the value :func:`describe_event`
quotes) for every fault kind a drive can have.

Payloads are the ``Payload`` message of the specification's
``sparkplug_b.proto`` (beside this module); no metric aliases: every
message names its metrics, which costs bytes and spares a reader the
birth it may have missed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace

from ..core.criterion import Verdict
from ..core.decision import FaultKind
from ..status import DriveStatus, Snapshot
from . import sparkplug_b_pb2 as pb

NAMESPACE = "spBv1.0"
BDSEQ = "bdSeq"
REBIRTH = "Node Control/Rebirth"
VERSION = "version"
FAULT_PREFIX = "faults/"
SEQ_MODULO = 256  # seq and bdSeq run 0..255 and wrap (the specification)
DRIVE_FAULTS = tuple(k for k in FaultKind if k not in (FaultKind.CLEARED, FaultKind.BUS))  # BUS is the node's

# Counters a drive has from its first step on, though still zero: a metric first seen later
# needs a new DBIRTH (a birth declares every metric), which these are spared.
_NOT_EVALUATED = tuple(v.name.lower() for v in Verdict if not v.judged)

# Snapshot fields that are no metric: the device id itself, the live view's own
# sparkline, the payload's timestamp, the devices, the local event lines.
_DRIVE_SKIPPED = frozenset({"name", "spark"})
_NODE_SKIPPED = frozenset({"time", "drives", "events"})

BOOLEAN, STRING, DOUBLE, INT64, UINT64, DATETIME = (pb.Boolean, pb.String, pb.Double, pb.Int64, pb.UInt64,
                                                   pb.DateTime)
_VALUE_FIELD = {BOOLEAN: "boolean_value", STRING: "string_value", DOUBLE: "double_value",
                INT64: "long_value", UINT64: "long_value", DATETIME: "long_value"}


@dataclass(frozen=True)
class Metric:
    name: str
    datatype: int  # a Sparkplug DataType
    value: object  # None is a null metric
    historical: bool = False
    timestamp: int | None = None  # ms since the epoch, when it differs from the payload's

    def same_value(self, other: Metric | None) -> bool:
        """Whether ``other`` carries the same value (nan equal to nan): no DDATA for it."""
        if other is None or other.datatype != self.datatype:
            return False
        a, b = self.value, other.value
        if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
            return True
        return a == b


def topic(group: str, message_type: str, node: str, device: str | None = None) -> str:
    """``spBv1.0/GROUP/TYPE/NODE[/DEVICE]``."""
    parts = [NAMESPACE, group, message_type, node] + ([device] if device is not None else [])
    return "/".join(parts)


def milliseconds(seconds: float) -> int:
    return int(round(seconds * 1000.0))


def metric(name: str, value: object) -> Metric:
    """A metric whose Sparkplug type follows from the Python value."""
    if isinstance(value, bool):
        return Metric(name, BOOLEAN, value)
    if isinstance(value, int):
        return Metric(name, UINT64 if value >= 0 else INT64, value)
    if isinstance(value, float):
        return Metric(name, DOUBLE, value)
    if isinstance(value, str):
        return Metric(name, STRING, value)
    raise TypeError(f"no Sparkplug type for metric {name!r} of {type(value).__name__}")


def _field_metrics(obj: object, skipped: frozenset[str]) -> list[Metric]:
    out = []
    for f in fields(obj):  # type: ignore[arg-type]
        if f.name in skipped:
            continue
        value = getattr(obj, f.name)
        if isinstance(value, Mapping):
            out += [metric(f"{f.name}/{key}", v) for key, v in sorted(value.items())]
        elif isinstance(value, tuple):
            out.append(Metric(f.name, STRING, ", ".join(value)))
        elif f.name.endswith("_time"):  # a wall-clock time, or None
            out.append(Metric(f.name, DATETIME, None if value is None else milliseconds(value)))
        else:
            out.append(metric(f.name, value))
    return out


def drive_metrics(drive: DriveStatus, fault_metrics: Mapping[FaultKind, float]) -> dict[str, Metric]:
    """Every metric of one drive; ``fault_metrics`` the metric of each kind's last raise or clear."""
    drive = replace(drive, not_evaluated={**dict.fromkeys(_NOT_EVALUATED, 0), **drive.not_evaluated})
    out = _field_metrics(drive, _DRIVE_SKIPPED)
    out.append(Metric("margin", DOUBLE, drive.margin))
    for kind in DRIVE_FAULTS:
        out.append(Metric(FAULT_PREFIX + kind.label, BOOLEAN, kind.label in drive.active))
        out.append(Metric(f"{FAULT_PREFIX}{kind.label}/metric", DOUBLE, fault_metrics.get(kind, math.nan)))
    return {m.name: m for m in out}


def node_metrics(snapshot: Snapshot, version: str) -> dict[str, Metric]:
    """The edge node's metrics: bus, frames, alarms, errors, the publisher's counts, version."""
    out = _field_metrics(snapshot, _NODE_SKIPPED)
    out.append(Metric(VERSION, STRING, version))
    return {m.name: m for m in out}


def fault_change(kind: FaultKind, raised: bool, value: float, *, time: float, historical: bool) -> list[Metric]:
    """The two metrics of a raise or clear, stamped with the time it happened."""
    stamp = milliseconds(time)
    return [Metric(FAULT_PREFIX + kind.label, BOOLEAN, raised, historical, stamp),
            Metric(f"{FAULT_PREFIX}{kind.label}/metric", DOUBLE, value, historical, stamp)]


def encode(metrics: Iterable[Metric], timestamp: int, seq: int | None) -> bytes:
    """A Sparkplug B payload; ``seq`` None for NDEATH, which carries none."""
    payload = pb.Payload(timestamp=timestamp)
    if seq is not None:
        payload.seq = seq
    for m in metrics:
        out = payload.metrics.add(name=m.name, datatype=m.datatype)
        if m.timestamp is not None:
            out.timestamp = m.timestamp
        if m.historical:
            out.is_historical = True
        if m.value is None:
            out.is_null = True
        elif m.datatype == INT64:
            out.long_value = int(m.value) & 0xFFFF_FFFF_FFFF_FFFF  # two's complement, as the spec says
        else:
            setattr(out, _VALUE_FIELD[m.datatype], m.value)
    return payload.SerializeToString()


@dataclass(frozen=True)
class Decoded:
    timestamp: int | None
    seq: int | None
    metrics: tuple[Metric, ...]


def decode(data: bytes) -> Decoded:
    """A payload back into metrics (the fleet monitor's side); raises ``ValueError`` if it is none.

    Types this daemon does not publish come back as None values.
    """
    payload = pb.Payload()
    try:
        payload.ParseFromString(data)
    except Exception as err:  # protobuf's DecodeError, from either of its implementations
        raise ValueError(f"not a Sparkplug B payload: {err}") from err
    out = []
    for m in payload.metrics:
        value: object = None
        if not m.is_null and m.datatype in _VALUE_FIELD:
            value = getattr(m, _VALUE_FIELD[m.datatype])
            if m.datatype == INT64 and value >= 1 << 63:
                value -= 1 << 64
        out.append(Metric(m.name, m.datatype, value, m.is_historical,
                          m.timestamp if m.HasField("timestamp") else None))
    return Decoded(payload.timestamp if payload.HasField("timestamp") else None,
                   payload.seq if payload.HasField("seq") else None, tuple(out))
