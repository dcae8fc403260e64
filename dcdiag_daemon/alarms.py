"""Alarm frames on the bus: the faults as a CANopen master must hold them, within a hard rate bound.

The daemon is one EMCY producer (CiA 301) for many drives.  A master keeps
one list of active errors per producer: each EMCY with an error code adds
to it, one with error code 0x0000 (error reset) empties it (the canopen
library's ``EmcyConsumer.active`` does exactly this).  So the frames go out
in this order of need, as the rate budget allows:

1. an error reset (0x0000, DriveId = the drive that cleared) whenever the
   master's list holds a fault no longer active, or a drive whose last
   frame says raised has cleared; the error register (0x1001, the
   producer's) still says 0x81 while other faults are active;
2. the EMCY of each drive whose last frame does not say what is true now;
3. the EMCY of every active fault the master's list lacks (after a reset):
   the others, re-announced;
4. repeats of every active fault every ``repeat_interval``, for a master
   that came late.

What is sent is the newest state, never a queue of stale transitions: a
drive that raised and cleared twice while waiting for budget costs nothing
more.  After the last change, each drive's last frame is true again after
at most one frame per changed drive (the longest waiting first, so none
starves), and the master's list equals the active faults after one frame
more per fault active.  At start the first frame is an error reset, so that
a master's list from before a restart goes; faults carried over a restart
(``carry_over``) are then announced like any other.

All alarm frames together never exceed ``max_rate`` frames in any one second
(a sliding window, not an average).  A frame the interface refuses (full
queue, link down) is counted and tried again; nothing here ever blocks the
receive path.
"""

from __future__ import annotations

import logging
import math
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
BUS_DRIVE_ID = 0  # the DriveId of an alarm about the bus itself, and of the start's error reset


@dataclass
class AlarmCounts:
    sent: int = 0
    dropped_queue_full: int = 0  # ENOBUFS
    dropped_bus_down: int = 0  # ENETDOWN, ENXIO
    superseded: int = 0  # transitions never sent: a newer state of the drive went out instead
    send_errors: int = 0
    suppressed_listen_only: int = 0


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
        # the truth: per drive, its active faults (in the order raised) and their metrics
        self._active: dict[int, dict[FaultKind, float]] = {}
        self._clear_metric: dict[int, float] = {}  # per drive, the metric of its last clear
        self._raised: set[int] = set()  # drives with a fault raised (or carried over) since the start
        # the bus's picture: per drive the fault its last frame said (CLEARED: none); the master's list
        self._shown: dict[int, FaultKind] = {}
        self._listed: set[tuple[int, FaultKind]] = set()
        self._reset_due = True  # the master's list is unknown (a restart): the first frame is a reset
        self._waiting: dict[int, float] = {}  # drives whose last frame is not true now, since when
        self._next_repeat: dict[tuple[int, FaultKind], float] = {}
        self._changed = True  # something may be due besides repeats
        self._sent_times: deque[float] = deque()
        self._counter = 0
        self._logged_error = False

    # -- the truth -----------------------------------------------------------

    def submit(self, drive_id: int, event: FaultEvent, now: float) -> None:
        """A raise or clear: the truth changes; send what the budget allows."""
        faults = self._active.setdefault(drive_id, {})
        if event.transition is Transition.RAISE:
            faults[event.kind] = event.value
            self._raised.add(drive_id)
        else:
            faults.pop(event.kind, None)
            self._next_repeat.pop((drive_id, event.kind), None)
            self._clear_metric[drive_id] = event.value
        self._changed_drive(drive_id, now)
        self.flush(now)

    def carry_over(self, drive_id: int, kind: FaultKind, metric: float, now: float) -> None:
        """A fault active before a restart: active now, and announced as any raise is."""
        self._active.setdefault(drive_id, {})[kind] = metric
        self._raised.add(drive_id)
        self._changed_drive(drive_id, now)

    def _changed_drive(self, drive_id: int, now: float) -> None:
        if self._picture_true(drive_id):
            if self._waiting.pop(drive_id, None) is not None:
                self.counts.superseded += 2  # a change and its undoing, neither sent
        elif drive_id not in self._waiting:
            self._waiting[drive_id] = now
        self._changed = True

    def _picture_true(self, drive_id: int) -> bool:
        faults = self._active.get(drive_id)
        shown = self._shown.get(drive_id)
        if faults:
            return shown in faults
        # never shown since the start: true, unless it cleared a fault it never raised since (one from
        # before a restart, which the bus may still show)
        return shown is FaultKind.CLEARED or shown is None and (drive_id in self._raised
                                                                or drive_id not in self._clear_metric)

    @property
    def any_active(self) -> bool:
        return any(self._active.values())

    # -- the frames ----------------------------------------------------------

    def flush(self, now: float) -> None:
        """Send what is due, most needed first, within the rate bound."""
        while self._budget(now):
            frame = self._next_frame(now)
            if frame is None:
                return
            drive_id, fault, metric, on_sent = frame
            if not self._send(drive_id, fault, metric, now):
                return  # refused: tried again at the next flush, not at once
            if on_sent is not None:
                on_sent()
                self._update_waiting(drive_id, now)

    @property
    def backlog(self) -> int:
        """About how many frames are due before the bus's picture is true (not counting repeats); 0 when it is."""
        unlisted = sum(1 for d, faults in self._active.items() for k in faults if (d, k) not in self._listed)
        return len(self._waiting) + unlisted + int(self._reset_due)

    def _next_frame(self, now: float):
        """(drive id, fault or CLEARED, metric, what its going out changes) of the frame most needed, or None.

        A repeat changes nothing (None); it is not tried again when refused.
        """
        if self._changed:
            frame = self._reset() or self._correction(now) or self._announcement(now)
            if frame is not None:
                return frame
            self._changed = False
        return self._repeat(now)

    def _reset(self):
        cleared = [d for d in self._waiting if not self._active.get(d)]
        stale = [d for d, kind in self._listed if kind not in self._active.get(d, ())]
        if not cleared and not stale and not self._reset_due:
            return None
        drive_id = min(cleared, key=self._waiting.__getitem__) if cleared else min(stale, default=BUS_DRIVE_ID)

        def sent() -> None:
            self._reset_due = False
            self._listed.clear()
            self._shown[drive_id] = FaultKind.CLEARED

        return drive_id, FaultKind.CLEARED, self._clear_metric.get(drive_id, math.nan), sent

    def _correction(self, now: float):
        if not self._waiting:
            return None
        drive_id = min(self._waiting, key=self._waiting.__getitem__)
        faults = self._active[drive_id]
        unlisted = [k for k in faults if (drive_id, k) not in self._listed]
        return self._announce(drive_id, unlisted[-1] if unlisted else next(reversed(faults)), now)

    def _announcement(self, now: float):
        for drive_id, faults in self._active.items():
            for kind in faults:
                if (drive_id, kind) not in self._listed:
                    return self._announce(drive_id, kind, now)
        return None

    def _announce(self, drive_id: int, kind: FaultKind, now: float):
        def sent() -> None:
            self._listed.add((drive_id, kind))
            self._shown[drive_id] = kind
            self._next_repeat[(drive_id, kind)] = now + self.repeat_interval

        return drive_id, kind, self._active[drive_id][kind], sent

    def _repeat(self, now: float):
        due = [(t, key) for key, t in self._next_repeat.items()
               if t <= now and key[1] in self._active.get(key[0], ())]
        if not due:
            return None
        _, (drive_id, kind) = min(due)
        self._next_repeat[(drive_id, kind)] = now + self.repeat_interval
        self._shown[drive_id] = kind
        return drive_id, kind, self._active[drive_id][kind], None

    def _update_waiting(self, drive_id: int, now: float) -> None:
        if self._picture_true(drive_id):
            self._waiting.pop(drive_id, None)
        else:
            self._waiting.setdefault(drive_id, now)
            self._changed = True

    def _budget(self, now: float) -> bool:
        window = self._sent_times
        while window and window[0] <= now - 1.0:
            window.popleft()
        return len(window) < self.max_rate

    def _send(self, drive_id: int, fault: FaultKind, metric: float, now: float) -> bool:
        """One frame; True when it went out (or would have, listen-only)."""
        if self.transmit is None:
            self._sent_times.append(now)
            self.counts.suppressed_listen_only += 1
            return True
        data = encode_alarm(drive_id, int(fault), metric, self._counter, self.any_active)
        try:
            self.transmit(self.can_id, data)
        except TransmitQueueFull:
            self.counts.dropped_queue_full += 1
            return False
        except BusUnavailable:
            self.counts.dropped_bus_down += 1
            return False
        except Exception as err:  # noqa: BLE001 - a send error must not reach the receive path
            self.counts.send_errors += 1
            if not self._logged_error:
                log.error("cannot send alarm frame %#x: %s (further errors counted, not logged)", self.can_id, err)
                self._logged_error = True
            return False
        finally:
            # an attempt spends budget whether or not the queue takes it; stamped once it is over,
            # so that no max_rate + 1 frames fall within a second on the bus either
            self._sent_times.append(now if self.clock is None else max(now, self.clock()))
        self._counter = (self._counter + 1) & 0xFF
        self.counts.sent += 1
        return True
