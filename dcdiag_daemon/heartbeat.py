"""The daemon's CiA 301 heartbeat: a CANopen master sees the gateway alive, or lost.

One frame at COB-ID 0x700 + the daemon's node id, one data byte: its NMT
state.  The daemon is a self-starting node (it takes no NMT commands: it has
nothing a master could start or stop), so:

- at start, once the bus is first open, it sends the boot-up message (state
  0x00), as every CiA 301 heartbeat producer does on leaving initialisation.
  A master learns from it that the daemon restarted, even when the restart
  (systemd after a crash) was quicker than its heartbeat consumer time; the
  EMCY list it kept from before is void (the start's error reset says the
  same on the EMCY side).  Re-opening the bus is no restart: no boot-up then.
- at once after it, and every period from then on, a heartbeat saying
  operational (0x05): the daemon judges from its first frame.

The period is kept against its schedule, not against when the last frame
went out, so a loaded loop that ticks late does not make it drift; after a
stall longer than a period (the bus gone) it starts afresh rather than
sending the missed ones at once.  A heartbeat the interface refuses is
counted and not repeated: the next is due a period later, and a master
seeing one missing is right to worry.  The caller ticks it only while the
receive path is healthy, as the systemd watchdog is pinged: a heartbeat from
a daemon that no longer judges would tell a master a lie.  It reads no clock.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from .codec import NMT_BOOT_UP, NMT_OPERATIONAL, encode_heartbeat, heartbeat_can_id
from .errors import BusUnavailable, TransmitQueueFull

log = logging.getLogger(__name__)

DEFAULT_HEARTBEAT_MS = 1000
MAX_HEARTBEAT_MS = 0xFFFF  # CiA 301 0x1017, the producer heartbeat time: UNSIGNED16 ms


class Heartbeat:
    def __init__(self, node_id: int, period: float):
        """``period`` in seconds (> 0).  ``transmit(can_id, data)`` is set while the bus is open."""
        self.can_id = heartbeat_can_id(node_id)
        self.period = period
        self.transmit: Callable[[int, bytes], None] | None = None
        self.booted = False  # the boot-up message went out
        self.sent = 0  # heartbeats and the boot-up
        self.dropped = 0  # refused by the interface (full queue, link down) or failed
        self._due = -math.inf
        self._logged_error = False

    def tick(self, now: float) -> None:
        """Send what is due at ``now``: the boot-up and a heartbeat, or the period's heartbeat."""
        transmit = self.transmit
        if transmit is None or now < self._due:
            return
        if not self.booted:
            self.booted = self._send(transmit, NMT_BOOT_UP)
            if not self.booted:
                self._due = now + self.period  # tried again a period later, boot-up first
                return
        self._send(transmit, NMT_OPERATIONAL)
        due = self._due + self.period
        self._due = due if due > now else now + self.period

    def _send(self, transmit: Callable[[int, bytes], None], state: int) -> bool:
        try:
            transmit(self.can_id, encode_heartbeat(state))
        except (TransmitQueueFull, BusUnavailable):
            self.dropped += 1
            return False
        except Exception as err:  # noqa: BLE001 - a send error must not reach the receive path
            self.dropped += 1
            if not self._logged_error:
                log.error("cannot send heartbeat %#x: %s (further errors counted, not logged)", self.can_id, err)
                self._logged_error = True
            return False
        self.sent += 1
        return True
