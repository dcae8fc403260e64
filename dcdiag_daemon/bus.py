"""Opening the bus the way python-can users expect, and talking to it.

The flags are python-can's own, added by its ``can.cli.add_bus_arguments``
(``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``,
``--data-bitrate``, ``--timing``, ``--bus-kwargs``), with ``--bus`` kept as
an alias of ``--channel``.  Flags win; then python-can's own configuration
(``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``~/.canrc``,
``/etc/can.conf``); and when a channel is given but no interface anywhere,
socketcan.
"""

from __future__ import annotations

import argparse
import errno
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import can.cli

from .errors import BusError, BusUnavailable, ConfigurationError, TransmitQueueFull

DEFAULT_INTERFACE = "socketcan"


class BusConfigError(ConfigurationError, ValueError):
    """The bus settings cannot work (unknown interface, no channel): a configuration error."""


class NoSocketCan(BusError):
    """The kernel cannot open a CAN socket (EAFNOSUPPORT): retrying in-process cannot help, a restart may.

    A runtime failure (exit 1), not a configuration error: under systemd
    Restart=on-failure tries again with its own backoff, so CAN modules loaded
    later are picked up, and the journal holds one line per try.
    """


@dataclass(frozen=True)
class BusSettings:
    interface: str
    channel: str
    bitrate: int | None
    fd: bool = False
    data_bitrate: int | None = None
    timing: Any = None  # can.BitTiming or can.BitTimingFd, from --timing
    extra: Mapping[str, Any] = field(default_factory=dict)  # --bus-kwargs, handed to can.Bus as they are

    def describe(self) -> str:
        rate = f" at {self.bitrate // 1000} kbit/s" if self.bitrate else ""
        data = f", data {self.data_bitrate // 1000} kbit/s" if self.fd and self.data_bitrate else ""
        return f"{self.channel} ({self.interface}{' FD' if self.fd else ''}{rate}{data})"


BUS_FLAGS_TITLE = "bus (python-can's flags; they win over CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, ~/.canrc)"


def add_bus_arguments(parser: argparse.ArgumentParser) -> Any:
    """python-can's bus flags, as its own tools spell them, and ``--bus`` for ``-c/--channel``; their group."""
    can.cli.add_bus_arguments(parser, group_title=BUS_FLAGS_TITLE)
    group = parser._action_groups[-1]  # the group python-can has just added: argparse hands out no other handle
    for action in group._group_actions:
        if action.dest == "interface":  # not its 23 choices twice in every usage line
            action.metavar = "INTERFACE"
            action.help = f"{action.help} One of python-can's (can.VALID_INTERFACES), e.g. socketcan, virtual."
    group.add_argument("--bus", dest="channel", default=argparse.SUPPRESS, metavar="CHANNEL",
                       help="the same as -c/--channel (the name dcdiag gave it first)")
    return group


BUS_FLAG_DESTS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs")
"""Where ``add_bus_arguments`` puts its flags' values; each is absent unless given."""


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    """The settings from the flags of ``add_bus_arguments`` over python-can's configuration."""
    return resolve_settings(getattr(args, "channel", None), getattr(args, "interface", None),
                            getattr(args, "bitrate", None), fd=getattr(args, "fd", False),
                            data_bitrate=getattr(args, "data_bitrate", None), timing=getattr(args, "timing", None),
                            extra=getattr(args, "bus_kwargs", {}))


def resolve_settings(channel: str | None, interface: str | None, bitrate: int | None, *, fd: bool = False,
                     data_bitrate: int | None = None, timing: Any = None,
                     extra: Mapping[str, Any] | None = None) -> BusSettings:
    """The settings from flags over python-can's configuration."""
    config = {**can.util.load_file_config(), **can.util.load_environment_config()}
    chosen_channel = channel or config.get("channel")
    if chosen_channel is None:
        raise BusConfigError("no CAN channel: give -c/--channel CHANNEL, or set CAN_CHANNEL or a python-can "
                             "config file")
    chosen_interface = interface or config.get("interface") or DEFAULT_INTERFACE
    if chosen_interface not in can.VALID_INTERFACES:
        raise BusConfigError(f"unknown CAN interface {chosen_interface!r}; "
                             f"python-can knows: {', '.join(sorted(can.VALID_INTERFACES))}")
    rates = []
    for name, flag in (("bitrate", bitrate), ("data_bitrate", data_bitrate)):
        rate = flag if flag is not None else config.get(name)
        try:
            rates.append(int(rate) if rate else None)
        except ValueError:
            raise BusConfigError(f"CAN {name} {rate!r} from python-can's configuration is not a whole number") from None
    chosen_fd = fd or str(config.get("fd", "")).lower() in ("1", "true", "yes")
    return BusSettings(chosen_interface, str(chosen_channel), rates[0], chosen_fd, rates[1], timing, dict(extra or {}))


def filters_for(ids: Sequence[tuple[int, bool]]) -> list[dict]:
    """Exact-match ``can_filters`` for (can_id, is_extended) pairs."""
    return [{"can_id": i, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext} for i, ext in ids]


def open_bus(settings: BusSettings, filter_ids: Sequence[tuple[int, bool]]) -> can.BusABC:
    kwargs: dict[str, Any] = {**settings.extra, "interface": settings.interface, "channel": settings.channel,
                              "can_filters": filters_for(filter_ids)}
    for name in ("bitrate", "data_bitrate", "timing"):
        if getattr(settings, name):
            kwargs[name] = getattr(settings, name)
    if settings.fd:
        kwargs["fd"] = True
    try:
        return can.Bus(**kwargs)
    except OSError as err:
        if settings.interface == "socketcan" and err.errno == errno.EAFNOSUPPORT:
            raise NoSocketCan(f"BUS {settings.interface} {settings.channel}: this kernel has no SocketCAN "
                              f"({err.strerror}, errno {err.errno}): load its CAN modules "
                              "(modprobe can can_raw vcan) or give another -i/--interface") from None
        raise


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
