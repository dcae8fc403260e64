"""Freeze frames for the daemon and replay: the capture's windows written by the store.

The caller feeds every frame to :attr:`FreezeRecorder.on_frame` before the
pipeline judges it, tells :meth:`FreezeRecorder.on_raise` of each raise
(which opens a file and returns its name for the history), and calls
:meth:`FreezeRecorder.poll` with the frames' clock now and then, which
completes the windows that have ended.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..core.diagnosis import FaultEvent
from ..core.profile import DriveProfile
from ..codec import FrameDecoder
from .capture import FreezeCapture
from .store import FREEZE_DIRECTORY, FreezeStore

DEFAULT_BEFORE = 2.0  # s of frames kept before a raise
DEFAULT_AFTER = 1.0  # s after it


class FreezeRecorder:
    def __init__(self, store: FreezeStore, profiles: Sequence[DriveProfile], decoder: FrameDecoder,
                 before: float = DEFAULT_BEFORE, after: float = DEFAULT_AFTER, prefix: str = f"{FREEZE_DIRECTORY}/"):
        """``prefix`` goes before a file's name in what ``on_raise`` returns: the state directory's
        ``freeze/`` for the history, which names the files relative to the state directory."""
        if before < 0 or after < 0:
            raise ValueError(f"--freeze-before and --freeze-after must be >= 0 s, got {before:g} and {after:g}")
        self.store = store
        self.before = before
        self.after = after
        self.prefix = prefix
        self.capture = FreezeCapture(profiles, decoder, before, after)
        self.on_frame = self.capture.on_frame  # or the pipeline's keeping (Pipeline.capture), as the engine does

    def replace(self, profiles: Sequence[DriveProfile], decoder: FrameDecoder) -> None:
        """New profiles (a reload): the open windows are completed with what they have, the rings start anew."""
        self._complete(self.capture.close_all())
        self.capture = FreezeCapture(profiles, decoder, self.before, self.after)
        self.on_frame = self.capture.on_frame

    def on_raise(self, drive: int, name: str, event: FaultEvent) -> str | None:
        """Open the freeze-frame file of a raise of ``drive`` (its index); its name after ``prefix``.

        None where the disk refused (said once by the store).
        """
        file = self.store.unique_name(event.time, name, event.kind.label)
        before = self.capture.open(file, drive, event.time)
        if not self.store.begin(file, before):
            self.capture.discard(file)
            return None
        return self.prefix + file

    def poll(self, now: float) -> None:
        """Complete the windows that ended before ``now`` (the frames' clock)."""
        if self.capture.open_windows:
            self._complete(self.capture.completed(now))

    def close(self) -> None:
        """At a stop: the open windows are completed with the frames they have."""
        self._complete(self.capture.close_all())
        self.store.close()

    def _complete(self, done) -> None:
        for window, frames in done:
            self.store.finish(window.key, frames)
