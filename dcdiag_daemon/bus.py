"""Opening the bus the way python-can users expect, and talking to it.

Flags win; then python-can's own configuration (``CAN_INTERFACE``,
``CAN_CHANNEL``, ``CAN_BITRATE``, ``~/.canrc``, ``/etc/can.conf``); and when a
channel is given but no interface anywhere, socketcan.
"""

from __future__ import annotations

import errno
from collections.abc import Sequence
from dataclasses import dataclass

import can

from .errors import BusUnavailable, ConfigurationError, TransmitQueueFull

DEFAULT_INTERFACE = "socketcan"


class BusConfigError(ConfigurationError, ValueError):
    """The bus settings cannot work (unknown interface, no channel): a configuration error."""


@dataclass(frozen=True)
class BusSettings:
    interface: str
    channel: str
    bitrate: int | None

    def describe(self) -> str:
        rate = f" at {self.bitrate // 1000} kbit/s" if self.bitrate else ""
        return f"{self.channel} ({self.interface}{rate})"


def resolve_settings(channel: str | None, interface: str | None, bitrate: int | None) -> BusSettings:
    """The settings from flags over python-can's configuration."""
    config = {**can.util.load_file_config(), **can.util.load_environment_config()}
    chosen_channel = channel or config.get("channel")
    if chosen_channel is None:
        raise BusConfigError("no CAN channel: give --bus CHANNEL, or set CAN_CHANNEL or a python-can config file")
    chosen_interface = interface or config.get("interface") or DEFAULT_INTERFACE
    if chosen_interface not in can.VALID_INTERFACES:
        raise BusConfigError(f"unknown CAN interface {chosen_interface!r}; "
                             f"python-can knows: {', '.join(sorted(can.VALID_INTERFACES))}")
    rate = bitrate if bitrate is not None else config.get("bitrate")
    try:
        rate = int(rate) if rate else None
    except ValueError:
        raise BusConfigError(f"CAN bitrate {rate!r} from python-can's configuration is not a whole number") from None
    return BusSettings(chosen_interface, str(chosen_channel), rate)


def filters_for(ids: Sequence[tuple[int, bool]]) -> list[dict]:
    """Exact-match ``can_filters`` for (can_id, is_extended) pairs."""
    return [{"can_id": i, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext} for i, ext in ids]


def open_bus(settings: BusSettings, filter_ids: Sequence[tuple[int, bool]]) -> can.BusABC:
    kwargs = {"interface": settings.interface, "channel": settings.channel,
              "can_filters": filters_for(filter_ids)}
    if settings.bitrate:
        kwargs["bitrate"] = settings.bitrate
    return can.Bus(**kwargs)


def transmitter(bus: can.BusABC):
    """``transmit(can_id, data)`` on ``bus``, mapping the errors of a full or absent link."""

    def transmit(can_id: int, data: bytes) -> None:
        try:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=None)
        except can.CanOperationError as err:
            # python-can reports a full queue as ENOBUFS, or as "Transmit buffer full" without a code;
            # a link that is down answers ENETDOWN (once more after it is up), a deleted one ENXIO.
            if err.error_code in (errno.ENOBUFS, None):
                raise TransmitQueueFull(str(err)) from err
            if err.error_code in (errno.ENETDOWN, errno.ENXIO, errno.ENODEV):
                raise BusUnavailable(str(err)) from err
            raise

    return transmit


def link_is_up(channel: str) -> bool | None:
    """IFF_UP of a network interface from sysfs; None where there is no such file (not SocketCAN)."""
    try:
        with open(f"/sys/class/net/{channel}/flags", encoding="ascii") as f:
            return bool(int(f.read().strip(), 16) & 0x1)
    except (OSError, ValueError):
        return None


# Error frame classes (linux/can/error.h), carried in the error frame's id.
ERROR_CLASSES = {0x040: "bus_off", 0x100: "restarted", 0x004: "controller", 0x080: "bus_error",
                 0x008: "protocol", 0x020: "transceiver", 0x001: "tx_timeout", 0x002: "lost_arbitration",
                 0x010: "no_ack"}


def error_frame_kinds(can_id: int) -> list[str]:
    """The error classes an error frame reports."""
    return [name for bit, name in ERROR_CLASSES.items() if can_id & bit] or ["other"]
