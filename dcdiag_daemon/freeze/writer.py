"""The freeze store's disk work on a thread of its own: a slow or stuck disk never delays judging.

The daemon loop hands a file over (``begin`` at the raise, ``finish`` when
its window has ended) and goes on judging; the thread writes them in the
order handed over.  Bounded: at most ``max_pending`` files between their
begin and their finish on the thread, each holding at most a ring of frames;
a raise beyond that (a disk far behind a storm of faults) keeps no file, and
that is said once.  In replay (``max_pending`` None) every file is kept: a
replay has no bus to keep up with, and what waits for its disk is bounded by
the windows it has open (it cannot wait for room: the finishes that make
room come from its own thread).

``close`` (a clean stop) waits until everything handed over is written,
fsynced and named.  A ``kill -9`` leaves the files already named complete
and at most the ones being written as ``.part``, which the next start
removes (store.py).  What the store says (a full disk) is handed back to
the loop, which says it (``say``): the journal is the loop's.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

from .capture import Frame
from .store import FreezeStore

log = logging.getLogger(__name__)

MAX_PENDING = 32  # files handed over and not yet completed by the thread


class FreezeWriter:
    def __init__(self, store: FreezeStore, max_pending: int | None = MAX_PENDING):
        self.store = store
        self.max_pending = max_pending
        self.skipped = 0  # raises that found the thread max_pending files behind: no file
        self._warn = store.warn
        self._said: queue.SimpleQueue[str] = queue.SimpleQueue()
        store.warn = self._said.put  # the store speaks on this thread; the loop says it
        self._room = threading.Semaphore(max_pending) if max_pending is not None else None
        # a file's begin or finish; an event to set once all before it is done; None: stop
        self._jobs: queue.SimpleQueue[tuple[str, list[Frame], Callable[[], bytes] | None, bool]
                                      | threading.Event | None] = queue.SimpleQueue()
        self._said_behind = False
        self._thread = threading.Thread(target=self._run, name="dcdiag-freeze-writer", daemon=True)
        self._thread.start()

    def begin(self, name: str, frames: list[Frame]) -> bool:
        """Hand over a new file with its first frames; False (no file) where the thread is too far behind."""
        if self._room is not None and not self._room.acquire(blocking=False):
            self.skipped += 1
            if not self._said_behind:
                self._said_behind = True
                self._warn(f"freeze frames not kept: the disk of {self.store.directory} is {self.max_pending} "
                           f"files behind; judging goes on; said once")
            return False
        self._jobs.put((name, frames, None, False))
        return True

    def finish(self, name: str, frames: list[Frame], header: Callable[[], bytes] | None) -> None:
        """Hand over a file's last frames and its state header (made on the thread: ``header()``)."""
        self._jobs.put((name, frames, header, True))

    def say(self) -> None:
        """Say what the store said on the thread (call it from the loop)."""
        while True:
            try:
                text = self._said.get_nowait()
            except queue.Empty:
                return
            self._warn(text)

    def wait(self) -> None:
        """Until the thread has done everything handed over so far."""
        done = threading.Event()
        self._jobs.put(done)
        done.wait()

    def close(self) -> None:
        """Wait for every file handed over to be complete, then close the store."""
        self._jobs.put(None)
        self._thread.join()
        self.store.close()
        self.say()

    def _run(self) -> None:
        store = self.store
        while True:
            job = self._jobs.get()
            if job is None:
                return
            if isinstance(job, threading.Event):
                job.set()
                continue
            name, frames, header, last = job
            try:
                if last:
                    store.finish(name, frames, header() if header is not None else None)
                else:
                    store.begin(name, frames)  # a refusal is the store's to say
            except Exception as err:  # noqa: BLE001 - the thread must outlive one bad file
                log.error("writing freeze frames %s: %s", name, err, exc_info=err)
                self._said.put(f"freeze frames {name} not kept: {type(err).__name__}: {err}")
            finally:
                if last and self._room is not None:
                    self._room.release()
