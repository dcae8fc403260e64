"""Frames through python-can's virtual bus into the running daemon, in process, on one core.

The daemon runs its own loop (``Daemon.run``) in a thread, as in
tests/test_end_to_end.py, and opens its bus with its own filters and a
receive queue of ``RX_QUEUE`` frames; a sender sends with no timeout, so a
frame that finds the queue full is dropped, as a full socket buffer drops
it.  The process is pinned to one CPU, so the sender, the virtual bus and
the daemon share one core (and, being threads, one interpreter lock).

* sustained rate: the frames of the eight drives, sent at a paced rate for
  ``TRIAL_SECONDS``; the highest rate at which no frame is dropped and every
  frame is judged.  The search starts from the capacity (the rate when the
  sender blocks on a full queue instead of dropping) and backs off; a rate
  gets a second attempt, since another process taking the CPU for a few
  milliseconds drops frames at any rate near the capacity.
* what the virtual bus itself costs: at capacity, the CPU time of each
  thread per frame (``time.thread_time``, which waiting for the lock or for
  a frame does not count): the sender's ``send`` (a deep copy per
  receiver), the daemon thread's, and a bare receiver's (``recv`` with the
  daemon's filters and nothing else) in the daemon's place.  The daemon
  thread's less the bare receiver's is the daemon's own cost per frame; the
  rest is python-can's queueing and filtering, which SocketCAN does in the
  kernel.
* latency: the eight drives with ``raise_count`` 1 and ``clear_count`` 1
  at their real rate (one step of 17 frames a millisecond), each cruising
  with a plan that fails eq. 19 on every fourth step, two drives at a time:
  every step raises two drives' faults and clears the two before (4,000
  alarm frames a second).  The latency runs from the sender's ``send`` of the frame that
  completes a faulty step (found by a reference pipeline over the same
  frames) to the alarm frame's timestamp on the bus (the virtual bus stamps
  a frame when it is sent).
"""

from __future__ import annotations

import os
import statistics
import sys
import threading
import time
from itertools import count

import can

from dcdiag_daemon.bus import filters_for
from dcdiag_daemon.codec import ALARM_STRUCT, DEFAULT_NODE_ID, SYNC_ID, alarm_can_id
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.profile import DecisionSettings
from dcdiag_daemon.daemon import Daemon, DaemonOptions
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.simulated_frames import FRAME_SPACING, FrameEncoder

from . import drives
from .common import result

RX_QUEUE = 256  # frames: 30 ms of a saturated 1 Mbit/s bus
TRIAL_SECONDS = 2.0
TARGET_RATE = 34_000
TARGET_P99 = 2e-3
ALARMS = 10_000  # alarm frames to time, at least (half of them raises)
_channels = count()


def pin_to_one_cpu() -> int:
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def _messages(frames, t0: float) -> list[can.Message]:
    return [can.Message(timestamp=t0 + t, arbitration_id=can_id, data=data, is_extended_id=extended)
            for t, can_id, data, extended in frames]


class _Receiver:
    """The daemon's loop in a thread, or (bare) python-can's ``recv`` with the daemon's filters; its CPU time."""

    def __init__(self, channel: str, profiles, bare: bool, hooks=None, observers=(), **options):
        def open_bus(ids):
            return can.Bus(channel, interface="virtual", can_filters=filters_for(ids), rx_queue_size=RX_QUEUE)

        pipeline = Pipeline(profiles, time.time())
        self.daemon = None if bare else Daemon(open_bus, pipeline, channel, None,
                                               DaemonOptions(node_id=DEFAULT_NODE_ID, **options), hooks,
                                               observers=observers)
        self.bus = open_bus(pipeline.decoder.filter_ids()) if bare else None
        self.bare_received = 0
        self.cpu_seconds = 0.0
        self.stop_requested = threading.Event() if bare else self.daemon.stop_requested
        self.thread = threading.Thread(target=self._run, name="receiver")
        self.thread.start()
        while self.daemon is not None and self.daemon.bus is None:
            time.sleep(0.005)

    @property
    def received(self) -> int:
        return self.bare_received if self.daemon is None else self.daemon.engine.pipeline.counts.received

    def _run(self) -> None:
        start = time.thread_time()
        if self.daemon is not None:
            self.daemon.run()
        else:
            recv = self.bus.recv
            while not self.stop_requested.is_set():
                if recv(0.02) is not None:
                    self.bare_received += 1
            self.bus.shutdown()
        self.cpu_seconds = time.thread_time() - start

    def stop(self) -> None:
        self.stop_requested.set()
        self.thread.join()


def _send(sender: can.BusABC, messages, rate: float | None) -> int:
    """Send at ``rate`` frames/s, dropping a frame the full queue refuses; None: as fast as the queue takes them.

    Returns the frames dropped.
    """
    send = sender.send
    if rate is None:
        for message in messages:
            send(message)
        return 0
    dropped, i, n = 0, 0, len(messages)
    start = time.perf_counter()
    while i < n:
        due = min(n, int((time.perf_counter() - start) * rate) + 1)
        while i < due:
            try:
                send(messages[i], timeout=0)
            except can.CanOperationError:
                dropped += 1
            i += 1
        time.sleep(0.0002)  # let the receiver run; the next frames are due in a moment
    return dropped


def trial(profiles, frames, rate: float | None, bare: bool = False, hooks=None, observers=()) -> dict:
    """One run of ``frames`` at ``rate``: frames/s achieved, dropped, judged; CPU us per frame of each side.

    ``hooks``, ``observers``: the daemon's (bench/mqtt.py hands it an MQTT edge node this way).
    """
    channel = f"bench-e2e-{next(_channels)}"
    sender = can.Bus(channel, interface="virtual", preserve_timestamps=True)
    receiver = _Receiver(channel, profiles, bare, hooks, observers)
    messages = _messages(frames, time.time() + 0.05)
    try:
        start, sender_cpu = time.perf_counter(), time.thread_time()
        dropped = _send(sender, messages, rate)
        sender_cpu = time.thread_time() - sender_cpu
        deadline = time.monotonic() + 5.0
        while receiver.received < len(messages) - dropped and time.monotonic() < deadline:
            time.sleep(0.001)
        seconds = time.perf_counter() - start
    finally:
        receiver.stop()
        sender.shutdown()
    judged = receiver.received
    return {"rate": rate, "achieved": len(messages) / seconds, "dropped": dropped,
            "judged": judged, "complete": dropped == 0 and judged == len(messages),
            "sender_us": 1e6 * sender_cpu / len(messages), "receiver_us": 1e6 * receiver.cpu_seconds / len(messages)}


def highest_sustained(profiles, frames_for, seconds: float, rates: int, backoff: float = 0.92,
                      attempts: int = 2) -> tuple[float, list]:
    """The daemon's highest paced rate with no frame dropped over ``seconds``, searching down from its capacity."""
    capacity = trial(profiles, frames_for(60_000), None)["achieved"]
    rate, log = capacity, [{"capacity": round(capacity)}]
    for _ in range(rates):
        for _ in range(attempts):
            outcome = trial(profiles, frames_for(int(rate * seconds)), rate)
            log.append({k: round(v) if isinstance(v, float) else v for k, v in outcome.items()})
            if outcome["complete"]:
                return rate, log
        rate *= backoff
    return 0.0, log


# -- latency -------------------------------------------------------------

def toggling_drives():
    """The eight drives deciding on every judged step: raise on one failure, clear on one pass; gamma 0."""
    return drives.eight_drives(decision=DecisionSettings(window=1, raise_count=1, clear_count=1), gamma=0.0)


FAULTY_EVERY = 4  # steps: drive i's plan fails at the steps k = i and i + 1 mod FAULTY_EVERY


def toggling_frames(profiles, steps: int):
    """Every drive cruising at half its nominal speed; at its two faulty steps the plan asks 3x that (eq. 19 < 0).

    The first raises (the plan rising), the second fails at a steady plan, the step after them passes as
    the plan falls and the next at a steady plan clears: a pass is evidence that a fault is gone only in
    a condition the fault failed in (core.decision).
    """
    encoders = [FrameEncoder(p) for p in profiles]
    step = profiles[0].step
    frames = []
    for k in range(steps):
        t = k * step
        step_frames = [(SYNC_ID, b"", False)]
        for i, (p, encoder) in enumerate(zip(profiles, encoders)):
            w = 0.5 * p.nominal_speed
            values = {"current": 1.0, "speed": w, "position": w * t, "voltage": 0.5 * p.nominal_voltage,
                      "planned_speed": 3.0 * w if (k - i) % FAULTY_EVERY in (0, 1) else w}
            step_frames += encoder.encode(values)
        frames += [(t + n * FRAME_SPACING, *frame) for n, frame in enumerate(step_frames)]
    return frames


def latency(steps: int) -> dict:
    profiles = toggling_drives()
    frames = toggling_frames(profiles, steps)
    reference = Pipeline(profiles, 0.0)
    expected = []  # (frame index, node id, fault code on the bus) of every alarm, in order
    for i, (t, can_id, data, extended) in enumerate(frames):
        for drive, event in reference.on_frame(can_id, data, t, is_extended=extended):
            code = int(event.kind) if event.transition is Transition.RAISE else int(FaultKind.CLEARED)
            expected.append((i, drive.profile.node_id, code))
    completing = {i for i, _, _ in expected}
    channel = f"bench-latency-{next(_channels)}"
    sender = can.Bus(channel, interface="virtual", preserve_timestamps=True)
    receiver = _Receiver(channel, profiles, bare=False, max_alarm_rate=10**7)
    daemon = receiver.daemon
    step = profiles[0].step
    t0 = time.time() + 0.05
    messages = _messages(frames, t0)
    sent_at = {}
    try:
        send, now, wait = sender.send, time.time, time.sleep
        for i, message in enumerate(messages):
            if message.arbitration_id == SYNC_ID:  # a step's frames go out at its time, as the drives send them
                delay = message.timestamp - now()
                if delay > 0:
                    wait(delay)
            if i in completing:
                sent_at[i] = now()
            send(message)
        deadline = time.monotonic() + 5.0
        while daemon.engine.pipeline.counts.received < len(messages) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
    finally:
        receiver.stop()
    alarms = []
    while (msg := sender.recv(0)) is not None:
        if msg.arbitration_id == alarm_can_id(DEFAULT_NODE_ID):
            alarms.append(msg)
    sender.shutdown()
    # Each expected alarm is the next frame with its drive and code.  Between them go the other active
    # drives' EMCY again after each error reset (alarms.py, 3.: what a master's list needs), which no
    # step completes: a re-announced drive is active, so its own next expected frame is its clear and
    # is not mistaken for it.  After the last frame the drives fall silent: their "no data" alarms follow.
    matched = []  # (alarm frame, index of the frame that completed its step)
    frames_left = iter(alarms)
    for i, node, code in expected:
        alarm = next((a for a in frames_left if ALARM_STRUCT.unpack(a.data)[2:4] == (node, code)), None)
        if alarm is None:
            break
        matched.append((alarm, i))
    if len(matched) != len(expected):
        raise RuntimeError(f"{len(alarms)} alarm frames for {len(expected)} expected, {len(matched)} found in order")
    latencies = [a.timestamp - sent_at[i] for a, i in matched]
    raises = [x for x, (_, _, code) in zip(latencies, expected) if code != FaultKind.CLEARED]
    return {"alarms": len(latencies), "alarm_frames": len(alarms), "raises": len(raises), "steps": steps,
            "frames_per_s": round(len(frames) / (steps * step)), "alarms_per_s": round(len(latencies) / (steps * step)),
            "p50_ms": _ms(statistics.median(latencies)), "p99_ms": _ms(_quantile(latencies, 0.99)),
            "max_ms": _ms(max(latencies)), "raise_p50_ms": _ms(statistics.median(raises)),
            "raise_p99_ms": _ms(_quantile(raises, 0.99)), "p99": _quantile(latencies, 0.99)}


def _quantile(values, q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _ms(seconds: float) -> float:
    return round(seconds * 1e3, 3)


def run(quick: bool) -> dict:
    cpu = pin_to_one_cpu()
    # The sender stands for drives on a bus, which do not wait for the daemon: a thread waiting for
    # the interpreter lock must get it within 0.5 ms, not the default 5 ms, or it would send in bursts.
    sys.setswitchinterval(5e-4)
    profiles = drives.eight_drives()
    frames_for = lambda n: list(drives.stream(n))  # noqa: E731
    seconds, rates, backoff = (1.0, 4, 0.8) if quick else (TRIAL_SECONDS, 10, 0.92)
    daemon_rate, daemon_log = highest_sustained(profiles, frames_for, seconds, rates, backoff)
    at_capacity = trial(profiles, frames_for(100_000), None)
    bare = trial(profiles, frames_for(100_000), None, bare=True)
    steps = ALARMS * FAULTY_EVERY // (2 * len(profiles)) + 2  # a raise and a clear per faulty drive and step
    lat = latency(steps)
    p99 = lat.pop("p99")
    figures = {"cpu": cpu, "rx_queue_frames": RX_QUEUE, "sustained_frames_per_s": round(daemon_rate),
               "capacity_frames_per_s": round(at_capacity["achieved"]),
               "virtual_bus_alone_capacity_frames_per_s": round(bare["achieved"]),
               "cpu_us_per_frame": {"send": round(at_capacity["sender_us"], 2),
                                    "daemon_thread": round(at_capacity["receiver_us"], 2),
                                    "bare_recv": round(bare["receiver_us"], 2),
                                    "daemon_own": round(at_capacity["receiver_us"] - bare["receiver_us"], 2)},
               "latency": lat, "search": daemon_log}
    passed = daemon_rate >= TARGET_RATE and p99 < TARGET_P99
    return result("end_to_end", figures, f">= {TARGET_RATE} frames/s on one core with no frame dropped; "
                  f"alarm latency p99 < {TARGET_P99 * 1e3:g} ms over >= {ALARMS} alarms", passed, quick)
