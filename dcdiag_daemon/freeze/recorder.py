"""Freeze frames for the daemon and replay: the capture's windows written by the store, on a thread.

The caller hands its pipeline over (:meth:`FreezeRecorder.watch`: the
pipeline then keeps every frame in its drives' rings before judging it, and
checkpoints each drive's state now and then), tells
:meth:`FreezeRecorder.on_raise` of each raise (which names the file at once,
for the history, and hands its first frames to the writer thread), and calls
:meth:`FreezeRecorder.poll` with the frames' clock now and then, which hands
over the windows that have ended, each with the state header of the
checkpoint its frames begin after (freeze/state.py).  Nothing here waits for
the disk (freeze/writer.py), but ``close``, at a stop.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable, Sequence

from ..codec import FrameDecoder
from ..core.diagnosis import FaultEvent
from ..core.profile import DriveProfile
from .capture import FreezeCapture, Window
from .state import packed, profile_fingerprint, unpacked
from .store import FREEZE_DIRECTORY, SUFFIX, FreezeStore, freeze_name
from .writer import MAX_PENDING, FreezeWriter

DEFAULT_BEFORE = 2.0  # s of frames kept before a raise, at least
DEFAULT_AFTER = 1.0  # s after it
STATE_FORMAT = "dcdiag-daemon freeze state 1"  # a state header's "format": what replay knows how to load


class FreezeRecorder:
    def __init__(self, store: FreezeStore, profiles: Sequence[DriveProfile], decoder: FrameDecoder,
                 before: float = DEFAULT_BEFORE, after: float = DEFAULT_AFTER, prefix: str = f"{FREEZE_DIRECTORY}/",
                 max_pending: int | None = MAX_PENDING):
        """``prefix`` goes before a file's name in what ``on_raise`` returns: the state directory's
        ``freeze/`` for the history, which names the files relative to the state directory.  ``store``
        is started (its files listed); the recorder's writer thread owns it from here on.  A raise finding
        ``max_pending`` files waiting for the disk keeps none; None keeps every one (replay)."""
        if before < 0 or after < 0:
            raise ValueError(f"--freeze-before and --freeze-after must be >= 0 s, got {before:g} and {after:g}")
        self.store = store
        self.before = before
        self.after = after
        self.prefix = prefix
        self._taken = set(store.files)  # names in use: the files at the start, and the last ones given
        self._given: deque[str] = deque()
        self.writer = FreezeWriter(store, max_pending)
        self._new_capture(profiles, decoder)

    def _new_capture(self, profiles: Sequence[DriveProfile], decoder: FrameDecoder) -> None:
        self.capture = FreezeCapture(profiles, decoder, self.before, self.after, snapshot=packed)
        self.on_frame = self.capture.on_frame  # or the pipeline's keeping (watch), as the engine does
        self._drives = [{"drive": p.name, "node_id": p.node_id, "profile": profile_fingerprint(p)} for p in profiles]

    def watch(self, pipeline) -> None:
        """``pipeline`` (of these profiles) keeps its frames here; its drives' states now are the first checkpoints."""
        pipeline.capture = self.capture
        for index, drive in enumerate(pipeline.drives):
            self.capture.checkpoint(index, drive, -math.inf)

    def replace(self, profiles: Sequence[DriveProfile], decoder: FrameDecoder) -> None:
        """New profiles (a reload): the open windows are completed with what they have, the rings start
        anew; ``watch`` the new pipeline next."""
        self._complete(self.capture.close_all())
        self._new_capture(profiles, decoder)

    def on_raise(self, drive: int, name: str, event: FaultEvent) -> str | None:
        """Open the freeze-frame file of a raise of ``drive`` (its index); its name after ``prefix``.

        None where the writer is too far behind (said once); a disk that refuses is said by the store,
        and leaves a name the history records and no file (``faults`` shows it so).
        """
        file = self._unique(freeze_name(event.time, name, event.kind.label))
        before = self.capture.open(file, drive, event.time)
        if not self.writer.begin(file, before):
            self.capture.discard(file)
            return None
        return self.prefix + file

    def poll(self, now: float) -> None:
        """Complete the windows that ended before ``now`` (the frames' clock); say what the writer said."""
        if self.capture.open_windows:
            self._complete(self.capture.completed(now))
        self.writer.say()

    def close(self) -> None:
        """At a stop: the open windows are completed with the frames they have, and written."""
        self._complete(self.capture.close_all())
        self.writer.close()

    def _complete(self, done) -> None:
        for window, frames in done:
            self.writer.finish(window.key, frames, self._header(window))

    def _header(self, window: Window) -> Callable[[], bytes] | None:
        """The state header of ``window``'s file, made on the writer thread; None without a checkpoint."""
        checkpoint = window.checkpoint
        if checkpoint is None:
            return None
        header = {"format": STATE_FORMAT, **self._drives[window.drive], "file": window.key,
                  "after_step": checkpoint.time if math.isfinite(checkpoint.time) else None}
        state = checkpoint.state  # packed (state.py)

        def made() -> bytes:
            text = json.dumps({**header, "state": unpacked(state)}, separators=(",", ":"))
            return (text + "\n").encode("ascii")
        return made

    def _unique(self, name: str) -> str:
        """``name``, or with -2, -3 ... where it is taken (two raises in one millisecond, or a replay again)."""
        stem, n, candidate = name[:-len(SUFFIX)], 2, name
        while candidate in self._taken:
            candidate, n = f"{stem}-{n}{SUFFIX}", n + 1
        self._taken.add(candidate)
        self._given.append(candidate)
        if len(self._given) > self.store.max_files:  # older files are gone by the bounds: their names free
            self._taken.discard(self._given.popleft())
        return candidate
