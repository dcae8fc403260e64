"""Alarm frames on the bus: every raise and clear, repeats, and a hard rate bound.

The daemon shares the bus with the machine's own control traffic, so all
alarm frames together never exceed ``max_rate`` frames in any one second
(a sliding window, not an average).  Raises and clears go first, in order;
while a fault stays active its alarm is repeated every ``repeat_interval``
seconds as the budget allows.  A full transmit queue drops the frame and
counts it; nothing here ever blocks the receive path.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from .codec import alarm_can_id, encode_alarm
from .core.decision import FaultKind, Transition
from .core.diagnosis import FaultEvent
from .errors import BusUnavailable, TransmitQueueFull

log = logging.getLogger(__name__)

DEFAULT_MAX_RATE = 20  # alarm frames per second, all drives together
DEFAULT_REPEAT_INTERVAL = 5.0  # s between repeats of an active fault
QUEUE_LIMIT = 256  # transitions waiting for budget; beyond it the oldest are dropped


@dataclass
class AlarmCounts:
    sent: int = 0
    dropped_queue_full: int = 0  # ENOBUFS
    dropped_bus_down: int = 0  # ENETDOWN, ENXIO
    dropped_backlog: int = 0  # waited too long behind the rate bound
    send_errors: int = 0
    suppressed_listen_only: int = 0


@dataclass
class _Alarm:
    drive_id: int
    fault: FaultKind  # CLEARED for a clear
    metric: float


class AlarmSender:
    def __init__(self, transmit: Callable[[int, bytes], None] | None, node_id: int, *,
                 max_rate: int = DEFAULT_MAX_RATE, repeat_interval: float = DEFAULT_REPEAT_INTERVAL,
                 clock: Callable[[], float] | None = None):
        """``transmit(can_id, data)`` sends one frame; None means listen-only.

        ``clock`` (the live daemon's; None in a replay, whose clock is the log's) stamps each
        frame for the rate bound when its send has returned: the ``now`` a caller hands in was
        read before the work of its batch (lines, the history's fsync) and may be late by it.
        """
        self.transmit = transmit
        self.clock = clock
        self.can_id = alarm_can_id(node_id)
        self.max_rate = max_rate
        self.repeat_interval = repeat_interval
        self.counts = AlarmCounts()
        self._pending: deque[_Alarm] = deque()
        self._sent_times: deque[float] = deque()
        self._active: dict[tuple[int, FaultKind], list[float]] = {}  # -> [metric, next repeat time]
        self._counter = 0
        self._logged_error = False

    def carry_over(self, drive_id: int, kind: FaultKind, metric: float, now: float) -> None:
        """A fault active before a restart: repeated from now on as if raised here, so that its clear goes out too."""
        self._active[(drive_id, kind)] = [metric, now]

    def submit(self, drive_id: int, event: FaultEvent, now: float) -> None:
        """Queue the frame of a raise or clear and send what the budget allows."""
        key = (drive_id, event.kind)
        if event.transition is Transition.RAISE:
            self._active[key] = [event.value, now + self.repeat_interval]
            self._pending.append(_Alarm(drive_id, event.kind, event.value))
        else:
            self._active.pop(key, None)
            self._pending.append(_Alarm(drive_id, FaultKind.CLEARED, event.value))
        if len(self._pending) > QUEUE_LIMIT:
            self._pending.popleft()
            self.counts.dropped_backlog += 1
        self.flush(now)

    def flush(self, now: float) -> None:
        """Send queued transitions, then due repeats, within the rate bound."""
        while self._pending and self._budget(now):
            self._send(self._pending.popleft(), now)
        if self._pending:
            return
        for (drive_id, kind), entry in self._active.items():
            if entry[1] > now:
                continue
            if not self._budget(now):
                return
            entry[1] = now + self.repeat_interval
            self._send(_Alarm(drive_id, kind, entry[0]), now)

    def _budget(self, now: float) -> bool:
        window = self._sent_times
        while window and window[0] <= now - 1.0:
            window.popleft()
        return len(window) < self.max_rate

    def _send(self, alarm: _Alarm, now: float) -> None:
        if self.transmit is None:
            self._sent_times.append(now)
            self.counts.suppressed_listen_only += 1
            return
        any_active = any(d == alarm.drive_id for d, _ in self._active)
        data = encode_alarm(alarm.drive_id, int(alarm.fault), alarm.metric, self._counter, any_active)
        try:
            self.transmit(self.can_id, data)
        except TransmitQueueFull:
            self.counts.dropped_queue_full += 1
            return
        except BusUnavailable:
            self.counts.dropped_bus_down += 1
            return
        except Exception as err:  # noqa: BLE001 - a send error must not reach the receive path
            self.counts.send_errors += 1
            if not self._logged_error:
                log.error("cannot send alarm frame %#x: %s (further errors counted, not logged)", self.can_id, err)
                self._logged_error = True
            return
        finally:
            # an attempt spends budget whether or not the queue takes it; stamped once it is over,
            # so that no max_rate + 1 frames fall within a second on the bus either
            self._sent_times.append(now if self.clock is None else max(now, self.clock()))
        self._counter = (self._counter + 1) & 0xFF
        self.counts.sent += 1

    @property
    def backlog(self) -> int:
        return len(self._pending)

