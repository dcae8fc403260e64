"""The frames around a raise: a ring per drive of its frames, and the windows still open.

Every frame of a drive's COB-IDs, and SYNC where its layout has one, goes
into that drive's ring before the pipeline judges it.  A raise opens a
window from ``before`` seconds before it to ``after`` seconds after it: the
"before" part is read from the ring at once, the "after" part once a later
time is polled.  The ring holds ``before + after`` seconds at the rate the
profile's layout sends (frames a step over the step time), with slack, and
never more than ``MAX_RING_FRAMES``: a bus busier than its profiles says
shortens the window, it never grows the memory.

The bus itself (bus-off, fault 5) has a window too (drive ``BUS``): every
drive's frames and the error frames (a ring of their own, ``keep_error``),
merged in time: what the bus carried up to the controller leaving it.

Frames are told apart by the order they arrived in (a count per ring), not
by their timestamps: a raise is dated by its step's start, and frames of
that step that arrived before the raise are "before" frames.

Checkpoints (with a ``snapshot`` function, freeze/state.py): every
``checkpoint_every`` s of a drive's steps its whole judging state is copied,
right after a step was judged, with its ring's count then.  A window then
begins at the newest checkpoint at least ``before`` s before the raise (so
its "before" part is ``before`` to ``before + checkpoint_every`` s long) and
carries that checkpoint: its state header, from which a replay of the file
judges exactly as the daemon did, whatever the detectors remember.  A drive
keeps only the checkpoints a raise from now on may still choose: at most
``before / checkpoint_every + 2``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final, Union

from ..codec import SYNC_ID, FrameDecoder, route_key
from ..core.profile import DriveProfile

Frame = tuple[float, int, Union[bytes, bytearray], bool, bool]  # timestamp, id, data, extended, remote

MAX_RING_FRAMES: Final = 100_000  # per drive: 11 MB or so of frames at most, whatever the profile says
RING_SLACK: Final = 1.25  # frames beyond the layout's count: SYNC jitter, a repeated or stray frame
SYNC_KEY: Final = route_key(SYNC_ID, False)
ERROR_RING_FRAMES: Final = 4096  # error frames kept for a bus-off's file: a storm of them shortens it, no more
BUS: Final = -1  # the "drive" of a window of the bus
CHECKPOINT_EVERY: Final = 1.0  # s of a drive's steps between two checkpoints of its state, at least
CHECKPOINTS_BACK: Final = 4  # at most this many checkpoints within --freeze-before: a long one spaces them out


def frames_per_step(profile: DriveProfile, decoder: FrameDecoder, drive: int) -> int:
    """How many frames one step of ``drive`` takes: its frame ids, and SYNC where its layout has it."""
    ids = sum(1 for route in decoder.routes.values() if any(t.drive == drive for t in route.targets))
    layout = profile.frames
    return ids + (1 if layout is not None and layout.sync else 0)


def ring_capacity(step: float, per_step: int, span: float) -> int:
    """Frames ``span`` seconds of a drive take at ``per_step`` frames a ``step``, with slack, bounded."""
    needed = math.ceil(span / step * per_step * RING_SLACK) + per_step
    return max(1, min(MAX_RING_FRAMES, needed))


class FrameRing:
    """The last ``capacity`` frames, overwritten in place; ``count`` frames were appended in all.

    A frame's fields are kept in lists side by side, not as a tuple per frame: compiled, a tuple made per
    frame was most of what keeping a frame cost (the garbage collector tracks each, walks it once and
    untracks it, and frees it when overwritten: about 2,000 instructions a frame).  The tuples are made
    for the frames a window takes (``since``).  ``serial`` numbers a frame for its capture: a frame kept in
    several rings (SYNC, a frame id two drives share) is one frame in a window of the bus.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._times: list[float] = [math.nan] * capacity
        self._ids: list[int] = [0] * capacity
        self._data: list[bytes | bytearray] = [b""] * capacity
        self._extended: list[bool] = [False] * capacity
        self._remote: list[bool] = [False] * capacity
        self._serials: list[int] = [0] * capacity
        self._next = 0  # the slot of the next frame: count modulo capacity, kept without a division
        self.count = 0

    def append(self, timestamp: float, can_id: int, data: bytes | bytearray, is_extended: bool, is_remote: bool,
               serial: int) -> None:
        slot = self._next
        self._times[slot] = timestamp
        self._ids[slot] = can_id
        self._data[slot] = data
        self._extended[slot] = is_extended
        self._remote[slot] = is_remote
        self._serials[slot] = serial
        self._next = slot + 1 if slot + 1 < self.capacity else 0
        self.count += 1

    def since(self, first: int, start: float = -math.inf, end: float = math.inf) -> list[Frame]:
        """Frames from the ``first``-th appended on (as far as the ring still holds them) timed in [start, end]."""
        return [frame for _, frame in self.numbered_since(first, start, end)]

    def numbered_since(self, first: int, start: float = -math.inf,
                       end: float = math.inf) -> list[tuple[int, Frame]]:
        """``since``, each frame with its serial."""
        out: list[tuple[int, Frame]] = []
        times, capacity = self._times, self.capacity
        for n in range(max(first, self.count - capacity), self.count):
            slot = n % capacity
            time = times[slot]
            if start <= time <= end:
                out.append((self._serials[slot], (time, self._ids[slot], self._data[slot], self._extended[slot],
                                                  self._remote[slot])))
        return out


class Checkpoint:
    """A drive's judging state right after its step at ``time``, when its ring had ``count`` frames."""

    def __init__(self, time: float, count: int, state: object):
        self.time = time
        self.count = count
        self.state = state


class Window:
    """An open capture: ``drive``'s frames from ``start`` to ``end``; ``key`` names it for the caller;
    ``checkpoint`` the state its frames begin after, None where it has none (its frames begin at ``start``)."""

    def __init__(self, key: str, drive: int, start: float, end: float, opened_at: int,
                 checkpoint: Checkpoint | None = None):
        self.key = key
        self.drive = drive
        self.start = start
        self.end = end
        self.opened_at = opened_at  # the ring's count when it opened: later frames are "after" frames
        self.checkpoint = checkpoint
        self.opened_counts: list[int] = []  # a window of the bus: each ring's count when it opened


class FreezeCapture:
    """Rings of every drive of ``decoder``, and the windows open around raises."""

    def __init__(self, profiles: Sequence[DriveProfile], decoder: FrameDecoder, before: float, after: float,
                 snapshot: Callable[[object], object] | None = None):
        """``snapshot(drive)``: a copy of a drive's judging state, for checkpoints; None takes none."""
        self.before = before
        self.after = after
        self.snapshot = snapshot
        self.checkpoint_every = max(CHECKPOINT_EVERY, before / CHECKPOINTS_BACK)
        span = before + after + (self.checkpoint_every if snapshot is not None else 0.0)
        self.rings = [FrameRing(ring_capacity(p.step, frames_per_step(p, decoder, i), span))
                      for i, p in enumerate(profiles)]
        self.checkpoints: list[list[Checkpoint]] = [[] for _ in profiles]
        self._due = [-math.inf] * len(profiles)  # the step time from which each drive's next checkpoint is due
        self.failed_checkpoints = 0  # snapshots that raised: those windows have no state header
        self.errors = FrameRing(ERROR_RING_FRAMES)
        by_key: dict[int, list[FrameRing]] = {}
        for key, route in decoder.routes.items():
            drives = sorted({t.drive for t in route.targets})
            by_key[key] = [self.rings[d] for d in drives]
        if decoder.sync_drives:
            by_key[SYNC_KEY] = [self.rings[d] for d in decoder.sync_drives]
        self._by_key = by_key
        self._serial = 0  # frames kept so far: each frame's serial in its rings
        self._open: list[Window] = []

    def on_frame(self, can_id: int, data: bytes | bytearray, timestamp: float, is_extended: bool = False,
                 is_remote: bool = False) -> None:
        """One received frame, before the pipeline judges it; frames of no drive are not kept."""
        self.keep(route_key(can_id, is_extended), can_id, data, timestamp, is_extended, is_remote)

    def keep(self, key: int, can_id: int, data: bytes | bytearray, timestamp: float, is_extended: bool,
             is_remote: bool) -> None:
        """``on_frame`` for a caller that has the frame's ``codec.route_key`` already (the pipeline)."""
        rings = self._by_key.get(key)
        if rings is not None:
            serial = self._serial = self._serial + 1
            for ring in rings:
                ring.append(timestamp, can_id, data, is_extended, is_remote, serial)

    def keep_error(self, logged_id: int, data: bytes | bytearray, timestamp: float) -> None:
        """An error frame, kept for a window of the bus; ``logged_id`` its id as candump writes it (its
        classes and CAN_ERR_FLAG: an extended id)."""
        serial = self._serial = self._serial + 1
        self.errors.append(timestamp, logged_id, data, True, False, serial)

    def stepped(self, index: int, drive: object, time: float) -> None:
        """Drive ``index`` (``drive``, for ``snapshot``) judged its step at ``time``: a checkpoint, if one is due."""
        if time >= self._due[index] and self.snapshot is not None:
            self._due[index] = time + self.checkpoint_every
            self.checkpoint(index, drive, time)

    def checkpoint(self, index: int, drive: object, time: float) -> None:
        """A checkpoint of drive ``index`` now (after its step at ``time``; -inf: before any frame)."""
        snapshot = self.snapshot
        if snapshot is None:
            return
        try:
            state = snapshot(drive)
        except Exception:  # noqa: BLE001 - a state that cannot be copied leaves the files without a header
            self.failed_checkpoints += 1
            return
        kept = self.checkpoints[index]
        kept.append(Checkpoint(time, self.rings[index].count, state))
        # the oldest goes once the next one is before enough for a raise now
        while len(kept) > 2 and kept[1].time <= time - self.before:
            del kept[0]

    def open(self, key: str, drive: int, raise_time: float) -> list[Frame]:
        """A window around a raise of ``drive`` at ``raise_time``; returns its "before" frames.

        They begin after the newest checkpoint at least ``before`` s before the raise whose frames
        the ring still holds, or, without one, ``before`` s before it.  ``drive`` ``BUS``: the bus's.
        """
        if drive == BUS:
            return self._open_bus(key, raise_time)
        ring = self.rings[drive]
        chosen: Checkpoint | None = None
        for checkpoint in self.checkpoints[drive]:
            if checkpoint.time <= raise_time - self.before and checkpoint.time < raise_time \
                    and checkpoint.count >= ring.count - ring.capacity:
                chosen = checkpoint
        if chosen is None:
            window = Window(key, drive, raise_time - self.before, raise_time + self.after, ring.count)
            frames = ring.since(0, window.start)
        else:
            window = Window(key, drive, chosen.time, raise_time + self.after, ring.count, chosen)
            frames = ring.since(chosen.count)
        self._open.append(window)
        return frames

    def _open_bus(self, key: str, raise_time: float) -> list[Frame]:
        rings = self._bus_rings()
        window = Window(key, BUS, raise_time - self.before, raise_time + self.after, 0)
        window.opened_counts = [ring.count for ring in rings]
        self._open.append(window)
        return _merged([ring.numbered_since(0, window.start) for ring in rings])

    def _bus_rings(self) -> list[FrameRing]:
        return [*self.rings, self.errors]

    def _after(self, window: Window) -> list[Frame]:
        """The frames of ``window`` since it opened, to its end."""
        if window.drive != BUS:
            return self.rings[window.drive].since(window.opened_at, end=window.end)
        return _merged([ring.numbered_since(count, end=window.end)
                        for ring, count in zip(self._bus_rings(), window.opened_counts)])

    @property
    def open_windows(self) -> int:
        return len(self._open)

    def completed(self, now: float) -> list[tuple[Window, list[Frame]]]:
        """The windows that ended before ``now``, each with its "after" frames; they are closed."""
        if not self._open:
            return []
        done = [w for w in self._open if w.end < now]
        if done:
            self._open = [w for w in self._open if w.end >= now]
        return [(w, self._after(w)) for w in done]

    def discard(self, key: str) -> None:
        """Close the window ``key`` without its frames (its file could not be opened)."""
        self._open = [w for w in self._open if w.key != key]

    def close_all(self) -> list[tuple[Window, list[Frame]]]:
        """Every open window, with the "after" frames it has so far (at a stop or a reload)."""
        done, self._open = self._open, []
        return [(w, self._after(w)) for w in done]


def _merged(parts: list[list[tuple[int, Frame]]]) -> list[Frame]:
    """The frames of several rings (each with its serial) in time, each once (SYNC and a frame two drives
    share are in both rings)."""
    seen: set[int] = set()
    out: list[Frame] = []
    for part in parts:
        for serial, frame in part:
            if serial not in seen:
                seen.add(serial)
                out.append(frame)
    out.sort(key=_time)  # stable: frames of one time keep their ring's order
    return out


def _time(frame: Frame) -> float:
    return frame[0]
