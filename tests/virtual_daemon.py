"""A live daemon in a thread on python-can's virtual bus, with a bus to send on and one that hears all.

What the in-process end-to-end tests share: frames sent on ``sender`` reach
the daemon as from the drives, and ``capture`` hears whatever the daemon
sends (alarm frames, heartbeats).
"""

import itertools
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

import can

from dcdiag_daemon.bus import filters_for
from dcdiag_daemon.daemon import Daemon, DaemonOptions, Hooks
from dcdiag_daemon.pipeline import Pipeline

_channels = itertools.count()


class Settling:
    """The daemon's tick hook: set once every frame asked for is handled and no alarm waits to be sent.

    The loop ticks after it has handled a frame and flushed the alarms, so from then on everything
    the frames caused is on the bus: a condition to wait on, instead of a sleep.
    """

    def __init__(self):
        self.frames: int | None = None
        self.done = threading.Event()
        self.daemon: Daemon | None = None

    def on_tick(self, now: float, healthy: bool) -> None:
        engine = self.daemon.engine
        if self.frames is not None and engine.pipeline.counts.received >= self.frames and engine.alarms.backlog == 0:
            self.done.set()


@dataclass
class LiveDaemon:
    daemon: Daemon
    sender: can.BusABC  # keeps the timestamps it is given
    capture: can.BusABC
    thread: threading.Thread
    settling: Settling
    channel: str  # the virtual bus's, for another client (a CANopen master) to join

    def stop(self) -> None:
        """Stop the daemon and wait for its loop to end (it closes its bus)."""
        self.daemon.stop_requested.set()
        self.thread.join()

    def wait_received(self, count: int, timeout: float = 120.0) -> None:
        """Until the daemon has received ``count`` frames."""
        deadline = time.monotonic() + timeout
        while self.daemon.engine.pipeline.counts.received < count and time.monotonic() < deadline:
            time.sleep(0.02)
        assert self.daemon.engine.pipeline.counts.received == count

    def wait_settled(self, count: int, timeout: float = 120.0) -> None:
        """Until the daemon has handled ``count`` frames and sent every alarm they caused."""
        self.settling.done.clear()
        self.settling.frames = count
        assert self.settling.done.wait(timeout), \
            f"{self.daemon.engine.pipeline.counts.received} of {count} frames handled"
        assert self.daemon.engine.pipeline.counts.received == count

    def play(self, messages: list[can.Message], lead: float, timeout: float = 60.0) -> None:
        """Send ``messages`` in real time, each ``lead`` s before its own timestamp (so that a late send
        is never silence), and wait until the daemon has received them all."""
        for msg in messages:
            ahead = msg.timestamp - lead - time.time()
            if ahead > 0.002:
                time.sleep(ahead)
            self.sender.send(msg)
        self.wait_received(len(messages), timeout=timeout)

    def captured(self, can_id: int) -> list[can.Message]:
        """The frames of ``can_id`` heard so far (and not taken before)."""
        out = []
        while (msg := self.capture.recv(0)) is not None:
            if msg.arbitration_id == can_id:
                out.append(msg)
        return out


@contextmanager
def live_daemon(profiles, options: DaemonOptions | None = None, filtered: bool = True, observers=(), freeze=None,
                on_ready=None, channel: str | None = None):
    """``filtered``: the daemon's bus filters as it asks; off to let error frames through, which python-can
    filters by id on the virtual bus (SocketCAN passes them beside the filters).  ``freeze(pipeline)``
    makes the daemon's freeze-frame recorder.  ``on_ready(daemon)`` runs in the daemon's loop once its
    bus is open.  ``channel``: a bus others (a master) are on already."""
    channel = channel or f"live-{next(_channels)}"

    def open_bus(ids):
        return can.Bus(channel, interface="virtual", can_filters=filters_for(ids) if filtered else None)

    settling = Settling()
    pipeline = Pipeline(profiles, time.time())
    hooks = Hooks(on_tick=settling.on_tick, on_ready=(lambda: on_ready(daemon)) if on_ready else lambda: None)
    daemon = Daemon(open_bus, pipeline, channel, None, options or DaemonOptions(node_id=0x7E),
                    hooks=hooks, observers=observers, freeze=freeze(pipeline) if freeze else None)
    settling.daemon = daemon
    capture = can.Bus(channel, interface="virtual")
    sender = can.Bus(channel, interface="virtual", preserve_timestamps=True)
    thread = threading.Thread(target=daemon.run)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while daemon.bus is None and thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert daemon.bus is not None, "the daemon did not open its bus"
        yield LiveDaemon(daemon, sender, capture, thread, settling, channel)
    finally:
        daemon.stop_requested.set()
        thread.join()
        capture.shutdown()
        sender.shutdown()
