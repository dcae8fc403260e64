"""Reloading profiles off the receive path, within a bounded time.

A reload reads and checks files (yamlfile.py bounds each one), which must
never stop the daemon judging frames or pinging its watchdog: the loading
runs in a thread of its own, and the loop only takes the result when it is
there.  A load that has not finished within ``timeout`` seconds fails, and
says so; the thread is left to end by itself (a thread cannot be stopped),
its result unused.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from .errors import DcdiagError
from .reporting import one_line

RELOAD_TIMEOUT = 10.0  # s a reload may take before it is given up


def why(err: BaseException) -> str:
    """Why, in one line: our own errors' message; any other error's kind too (its message may be empty)."""
    text = one_line(str(err))
    if isinstance(err, DcdiagError) and text:
        return text
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class Reloader:
    """One reload at a time: ``start`` it, then ``poll`` from the loop until it answers."""

    def __init__(self, load: Callable[[], Any], timeout: float = RELOAD_TIMEOUT):
        self.load = load
        self.timeout = timeout
        self._thread: threading.Thread | None = None
        self._deadline = 0.0
        self._result: Any = None
        self._error: BaseException | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(self, now: float) -> bool:
        """Begin loading at ``now`` (the monotonic clock); False if a reload is already under way."""
        if self._thread is not None:
            return False
        self._result, self._error = None, None
        self._deadline = now + self.timeout
        self._thread = threading.Thread(target=self._run, name="reload", daemon=True)
        self._thread.start()
        return True

    def poll(self, now: float) -> tuple[Any, str | None] | None:
        """None while loading; else (what was loaded, None) or (None, why it failed, in one line)."""
        thread = self._thread
        if thread is None:
            return None
        if thread.is_alive():
            if now < self._deadline:
                return None
            self._thread = None
            return None, f"loading took longer than {self.timeout:g} s"
        self._thread = None
        if self._error is not None:
            return None, why(self._error)
        return self._result, None

    def _run(self) -> None:
        try:
            self._result = self.load()
        except BaseException as err:  # noqa: BLE001 - whatever it is, the loop says it in one line
            self._error = err
