"""Bytes in, readings out: the frame layouts of the profiles' DBC files.

cantools reads the DBC files and is the reference; for the layouts in use,
each frame id gets a precompiled ``struct.Struct`` that unpacks every signal
the profiles need in one call (byte-aligned integer and float signals, as
CiA 402 PDOs and most drive layouts are).  Any other signal is decoded by
cantools itself.  Either way a frame is checked like cantools checks it:
its length, finite values, and each signal's DBC range.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Final, cast

import cantools

from .core.profile import SYNC_COUNTER_MAX, DriveProfile
from .errors import DataError, ProfileError

SYNC_ID = 0x080  # CANopen SYNC
EMCY_BASE = 0x080  # CANopen EMCY: 0x080 + node id
HEARTBEAT_BASE = 0x700  # CANopen NMT error control (heartbeat, boot-up): 0x700 + node id
EXTENDED: Final = 1 << 31  # route key bit of 29-bit frames
MAX_STANDARD_ID: Final = 0x7FF  # 11 bits
MAX_EXTENDED_ID: Final = 0x1FFFFFFF  # 29 bits

Payload = bytes | bytearray  # python-can's Message.data is a bytearray, a log reader's frames bytes

SHIPPED_DRIVES = Path(__file__).parent / "drives"
SHIPPED_DBC = SHIPPED_DRIVES / "dcdiag.dbc"


def sync_data(step: int) -> bytes:
    """The data of step ``step``'s SYNC (from 0): its CiA 301 counter, 1 .. 240 and round again."""
    return bytes((step % SYNC_COUNTER_MAX + 1,))


def route_key(can_id: int, is_extended: bool) -> int:
    """One int per frame identity: 11-bit and 29-bit ids of equal value differ."""
    return can_id | EXTENDED if is_extended else can_id


class MalformedFrame(DataError, ValueError):
    """A frame of a known id whose content cannot be a measurement; ``kind`` says why."""

    def __init__(self, kind: str, detail: str):
        self.kind = kind
        super().__init__(detail)


@dataclass(frozen=True)
class Target:
    drive: int  # index into the profiles
    role: str
    minimum: float
    maximum: float


@dataclass(frozen=True)
class Route:
    """What one frame id carries: its targets, and how to get their values from the bytes.

    A precompiled route's ``unpack`` is a struct's ``unpack_from``, giving
    the raw fields in byte order, and ``scaling`` holds, per target, (its
    field, scale, offset); ``integers`` says that every field is an integer.
    Otherwise ``unpack`` is cantools' decode, giving the targets' values, and
    ``scaling`` is None.  ``checked`` is False where
    no content of the right length can give a non-finite or out-of-range
    value (integer signals whose whole raw range scales into their DBC
    range): such a frame needs no check per value.
    """

    message: str
    length: int
    targets: tuple[Target, ...]
    unpack: Callable[[Payload], Sequence[float]]
    scaling: tuple[tuple[int, float, float], ...] | None
    checked: bool
    integers: bool

    @property
    def precompiled(self) -> bool:
        return self.scaling is not None


@lru_cache(maxsize=None)
def load_dbc(path: str) -> Any:
    return cantools.database.load_file(path)


_INT_FORMATS = {(8, True): "b", (8, False): "B", (16, True): "h", (16, False): "H",
                (32, True): "i", (32, False): "I", (64, True): "q", (64, False): "Q"}
_FLOAT_FORMATS = {32: "f", 64: "d"}


def _byte_layout(signal: Any) -> tuple[int, str, str] | None:
    """(byte offset, struct code, byte order) of a byte-aligned signal, else None."""
    if signal.multiplexer_ids or signal.is_multiplexer:
        return None
    code = _FLOAT_FORMATS.get(signal.length) if signal.is_float else _INT_FORMATS.get((signal.length, signal.is_signed))
    if code is None:
        return None
    if signal.byte_order == "little_endian" and signal.start % 8 == 0:
        return signal.start // 8, code, "<"
    if signal.byte_order == "big_endian" and signal.start % 8 == 7:  # DBC start = MSB of the first byte
        return signal.start // 8, code, ">"
    return None


def _compile(message: Any, signals: list[Any]) -> tuple[Callable[[Payload], Sequence[float]], tuple | None, bool,
                                                        bool]:
    """(unpack, scaling, checked, integers) of a ``Route``: one struct for all ``signals`` when they allow it, else
    cantools."""
    found = [_byte_layout(s) for s in signals]
    layouts = [layout for layout in found if layout is not None]
    orders = {layout[2] for layout in layouts}
    if len(layouts) == len(signals) and len(orders) == 1:
        fields, pos = [], 0
        order = sorted(range(len(signals)), key=lambda i: layouts[i][0])
        for i in order:
            offset, code, _ = layouts[i]
            if offset < pos:  # overlapping signals: leave it to cantools
                break
            fields.append(("x" * (offset - pos)) + code)
            pos = offset + struct.calcsize(code)
        else:
            unpacker = struct.Struct(orders.pop() + "".join(fields))
            scaling = tuple((order.index(i), float(signal.scale), float(signal.offset))
                            for i, signal in enumerate(signals))
            checked = not all(_always_valid(layouts[i][1], signals[i], scale, offset)
                              for i, (_, scale, offset) in enumerate(scaling))
            integers = not any(code in _FLOAT_FORMATS.values() for _, code, _ in layouts)
            return unpacker.unpack_from, scaling, checked, integers
    names = [s.name for s in signals]

    def unpack_cantools(data: Payload) -> list[float]:
        decoded = message.decode(data, decode_choices=False, scaling=True)
        return [float(decoded[n]) for n in names]

    return unpack_cantools, None, True, False


def _always_valid(code: str, signal, scale: float, offset: float) -> bool:
    """Whether every raw value of an integer field scales to a finite value within the signal's DBC range.

    raw * scale + offset is monotonic in raw (IEEE rounding is), so the two
    ends of the raw range, computed as ``unpack`` computes values, decide.
    """
    if code in _FLOAT_FORMATS.values():
        return False
    bits = 8 * struct.calcsize(code)
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if code.islower() else (0, (1 << bits) - 1)
    minimum = -math.inf if signal.minimum is None else float(signal.minimum)
    maximum = math.inf if signal.maximum is None else float(signal.maximum)
    return all(math.isfinite(v) and minimum <= v <= maximum for v in (low * scale + offset, high * scale + offset))


class FrameDecoder:
    """Routes for every frame id the profiles name, validated against their DBC files."""

    def __init__(self, profiles: Sequence[DriveProfile]):
        wanted: dict[int, tuple[Any, list[Target], list[Any]]] = {}
        self.resolutions: list[dict[str, float]] = [{} for _ in profiles]
        """Per drive, role -> the step between two values its signal can carry (its DBC scale; 0 for a float)."""
        self.sync_drives = tuple(i for i, p in enumerate(profiles) if p.frames and p.frames.sync)
        for index, profile in enumerate(profiles):
            layout = profile.frames
            if layout is None:
                raise ProfileError(profile.source, "frames", "is required to judge a drive on a bus")
            db = self._database(profile.source, layout.dbc)
            for role, ref in layout.roles().items():
                key_name = f"frames.{role}"
                try:
                    message = db.get_message_by_name(ref.message)
                except KeyError:
                    raise ProfileError(profile.source, key_name,
                                       f"no message {ref.message!r} in {layout.dbc}") from None
                try:
                    signal = message.get_signal_by_name(ref.signal)
                except KeyError:
                    raise ProfileError(profile.source, key_name,
                                       f"no signal {ref.signal!r} in message {ref.message} of {layout.dbc}") from None
                can_id = message.frame_id + layout.id_offset
                bits, limit = (29, MAX_EXTENDED_ID) if message.is_extended_frame else (11, MAX_STANDARD_ID)
                if can_id > limit:
                    raise ProfileError(profile.source, key_name,
                                       f"COB-ID {can_id:#x} ({message.name}'s {message.frame_id:#x} + id_offset "
                                       f"{layout.id_offset:#x}) is beyond {bits} bits (at most {limit:#x})")
                key = route_key(can_id, message.is_extended_frame)
                if key == route_key(SYNC_ID, False) and self.sync_drives:
                    raise ProfileError(profile.source, key_name, "frame id 0x080 is the SYNC frame")
                entry = wanted.setdefault(key, (message, [], []))
                if entry[0].name != message.name or entry[0].length != message.length:
                    raise ProfileError(profile.source, key_name,
                                       f"frame id {key & ~EXTENDED:#x} is already {entry[0].name} of another profile")
                for other, other_signal in zip(entry[1], entry[2]):
                    if other.drive != index and other_signal.name == signal.name:
                        owner = profiles[other.drive]
                        raise ProfileError(profile.source, key_name,
                                           f"{message.name}.{signal.name} at COB-ID {can_id:#x} already carries the "
                                           f"{other.role} of {owner.name} ({owner.source}): one drive per signal of "
                                           "a frame; is node_id or id_offset right?")
                minimum = -math.inf if signal.minimum is None else float(signal.minimum)
                maximum = math.inf if signal.maximum is None else float(signal.maximum)
                entry[1].append(Target(index, role, minimum, maximum))
                self.resolutions[index][role] = 0.0 if signal.is_float else abs(float(signal.scale))
                entry[2].append(signal)
        self.routes: dict[int, Route] = {}
        for key, (message, targets, signals) in wanted.items():
            self.routes[key] = Route(message.name, message.length, tuple(targets), *_compile(message, signals))

    @staticmethod
    def _database(source: str, dbc: str) -> Any:
        try:
            return load_dbc(dbc)
        except Exception as err:  # cantools raises several kinds for a bad file
            raise ProfileError(source, "frames.dbc", f"cannot load {dbc}: {err}") from None

    def filter_ids(self) -> list[tuple[int, bool]]:
        """(can_id, is_extended) of every frame to receive, SYNC included where used."""
        ids = [(k & ~EXTENDED, bool(k & EXTENDED)) for k in self.routes]
        if self.sync_drives:
            ids.append((SYNC_ID, False))
        return sorted(ids)

    def decode(self, route: Route, data: Payload) -> list[float]:
        """The values of ``route``'s targets in ``data``; MalformedFrame if they cannot be."""
        if len(data) != route.length:
            raise MalformedFrame("length", f"{route.message}: {len(data)} bytes, expected {route.length}")
        raw = route.unpack(data)
        if route.scaling is None:
            values = list(raw)
        elif route.integers:
            # read as ints: compiled, an int becomes a double in C, where read as a float (below) it goes
            # through its __float__, a new float object per field; the same double either way
            fields = cast("tuple[int, ...]", raw)
            values = []
            for field, scale, offset in route.scaling:
                values.append(fields[field] * scale + offset)
        else:
            values = []
            for field, scale, offset in route.scaling:  # a loop: on CPython 3.11 cheaper than a comprehension
                values.append(raw[field] * scale + offset)
        if not route.checked:
            return values
        for target, value in zip(route.targets, values):
            if not math.isfinite(value):
                raise MalformedFrame("non_finite", f"{route.message}: {target.role} is {value}")
            if not target.minimum <= value <= target.maximum:
                raise MalformedFrame(
                    "out_of_range", f"{route.message}: {target.role} = {value:g} outside "
                    f"[{target.minimum:g}, {target.maximum:g}]")
        return values


# -- alarm frames ---------------------------------------------------------

# DcdiagAlarm of drives/dcdiag.dbc, in CiA 301 EMCY framing:
# error code u16, error register u8, DriveId u8, Fault u8, Metric i16 (x 0.001), Counter u8.
ALARM_STRUCT = struct.Struct("<HBBBhB")
ERROR_CODE_DEVICE_SPECIFIC = 0xFF00
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_MANUFACTURER = 0x80
METRIC_SCALE = 0.001
DEFAULT_NODE_ID = 0x7E  # the daemon's own node id: alarms at COB-ID 0x0FE


def alarm_can_id(node_id: int) -> int:
    return EMCY_BASE + node_id


def encode_alarm(drive_id: int, fault: int, metric: float, counter: int, any_active: bool) -> bytes:
    """The 8 data bytes of a DcdiagAlarm; ``fault`` 0 clears.

    The metric is clamped to the signal's range, so minus infinity (a stalled
    drive) reads -32.768 and nan reads 0.
    """
    error_code = ERROR_CODE_DEVICE_SPECIFIC + fault if fault else 0
    register = (ERROR_REGISTER_GENERIC | ERROR_REGISTER_MANUFACTURER) if any_active else 0
    return ALARM_STRUCT.pack(error_code, register, drive_id, fault, _metric_raw(metric), counter & 0xFF)


def _metric_raw(metric: float) -> int:
    if math.isnan(metric):
        return 0
    if math.isinf(metric):
        return -32768 if metric < 0 else 32767
    return max(-32768, min(32767, round(metric / METRIC_SCALE)))


# -- the heartbeat (DcdiagHeartbeat of drives/dcdiag.dbc) -------------------

# CiA 301 NMT states as a heartbeat carries them (one byte; bit 7 is node guarding's toggle, 0 here)
NMT_BOOT_UP: Final = 0x00
NMT_OPERATIONAL: Final = 0x05


def heartbeat_can_id(node_id: int) -> int:
    return HEARTBEAT_BASE + node_id


def encode_heartbeat(state: int) -> bytes:
    """The one data byte of a heartbeat (or, with ``NMT_BOOT_UP``, the boot-up message)."""
    return bytes((state,))
