"""The frames around a raise: a ring per drive of its frames, and the windows still open.

Every frame of a drive's COB-IDs, and SYNC where its layout has one, goes
into that drive's ring before the pipeline judges it.  A raise opens a
window from ``before`` seconds before it to ``after`` seconds after it: the
"before" part is read from the ring at once, the "after" part once a later
time is polled.  The ring holds ``before + after`` seconds at the rate the
profile's layout sends (frames a step over the step time), with slack, and
never more than ``MAX_RING_FRAMES``: a bus busier than its profiles says
shortens the window, it never grows the memory.

Frames are told apart by the order they arrived in (a count per ring), not
by their timestamps: a raise is dated by its step's start, and frames of
that step that arrived before the raise are "before" frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final, Union

from ..codec import SYNC_ID, FrameDecoder, route_key
from ..core.profile import DriveProfile

Frame = tuple[float, int, Union[bytes, bytearray], bool, bool]  # timestamp, id, data, extended, remote

MAX_RING_FRAMES: Final = 100_000  # per drive: 11 MB or so of frames at most, whatever the profile says
RING_SLACK: Final = 1.25  # frames beyond the layout's count: SYNC jitter, a repeated or stray frame
SYNC_KEY: Final = route_key(SYNC_ID, False)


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
    """The last ``capacity`` frames, overwritten in place; ``count`` frames were appended in all."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._frames: list[Frame | None] = [None] * capacity
        self._next = 0  # the slot of the next frame: count modulo capacity, kept without a division
        self.count = 0

    def append(self, frame: Frame) -> None:
        slot = self._next
        self._frames[slot] = frame
        self._next = slot + 1 if slot + 1 < self.capacity else 0
        self.count += 1

    def since(self, first: int, start: float = -math.inf, end: float = math.inf) -> list[Frame]:
        """Frames from the ``first``-th appended on (as far as the ring still holds them) timed in [start, end]."""
        out: list[Frame] = []
        frames, capacity = self._frames, self.capacity
        for n in range(max(first, self.count - capacity), self.count):
            frame = frames[n % capacity]
            if frame is not None and start <= frame[0] <= end:
                out.append(frame)
        return out


class Window:
    """An open capture: ``drive``'s frames from ``start`` to ``end``; ``key`` names it for the caller."""

    def __init__(self, key: str, drive: int, start: float, end: float, opened_at: int):
        self.key = key
        self.drive = drive
        self.start = start
        self.end = end
        self.opened_at = opened_at  # the ring's count when it opened: later frames are "after" frames


class FreezeCapture:
    """Rings of every drive of ``decoder``, and the windows open around raises."""

    def __init__(self, profiles: Sequence[DriveProfile], decoder: FrameDecoder, before: float, after: float):
        self.before = before
        self.after = after
        self.rings = [FrameRing(ring_capacity(p.step, frames_per_step(p, decoder, i), before + after))
                      for i, p in enumerate(profiles)]
        by_key: dict[int, list[FrameRing]] = {}
        for key, route in decoder.routes.items():
            drives = sorted({t.drive for t in route.targets})
            by_key[key] = [self.rings[d] for d in drives]
        if decoder.sync_drives:
            by_key[SYNC_KEY] = [self.rings[d] for d in decoder.sync_drives]
        self._by_key = by_key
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
            frame = (timestamp, can_id, data, is_extended, is_remote)
            for ring in rings:
                ring.append(frame)

    def open(self, key: str, drive: int, raise_time: float) -> list[Frame]:
        """A window around a raise of ``drive`` at ``raise_time``; returns its "before" frames."""
        ring = self.rings[drive]
        window = Window(key, drive, raise_time - self.before, raise_time + self.after, ring.count)
        self._open.append(window)
        return ring.since(0, window.start)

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
        return [(w, self.rings[w.drive].since(w.opened_at, end=w.end)) for w in done]

    def discard(self, key: str) -> None:
        """Close the window ``key`` without its frames (its file could not be opened)."""
        self._open = [w for w in self._open if w.key != key]

    def close_all(self) -> list[tuple[Window, list[Frame]]]:
        """Every open window, with the "after" frames it has so far (at a stop or a reload)."""
        done, self._open = self._open, []
        return [(w, self.rings[w.drive].since(w.opened_at, end=w.end)) for w in done]
