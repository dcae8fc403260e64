"""Frames/s through decode -> step assembly -> judging -> decision, beside the virtual bus's own rate.

The pipeline is fed in process through the daemon's event engine, as the
daemon's receive loop feeds it, with no bus.  Beside it, on the same frames, python-can's ``virtual`` bus as the
daemon uses it: one thread builds each frame as a ``can.Message`` and sends
it, another receives it on a bus with the daemon's filters (python-can
filters a virtual bus in Python; SocketCAN filters in the kernel).  That is
the rate the target compares with (can.md's 43k frames/s).  Given too: the
same with sending and receiving in one thread, one frame at a time (no
hand-over between threads, the cheapest the bus gets), with and without
the filters.
"""

from __future__ import annotations

import math
import tempfile
import threading

import can

from dcdiag_daemon.bus import filters_for
from dcdiag_daemon.engine import PERIODIC
from dcdiag_daemon.core.estimator import StateEstimator
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import preset
from dcdiag_daemon.pipeline import Pipeline

from . import drives
from .common import Stopwatch, rate, result
from .drives import SEED

TARGET_RATIO = 10.0


def pipeline_rate(profiles, frames) -> float:
    on_frame = drives.engine(profiles).on_frame
    with Stopwatch() as watch:
        for t, can_id, data, extended in frames:
            on_frame(t, can_id, data, extended, False, False, t)
    return rate(len(frames), watch.seconds)


def freeze_rate(profiles, frames) -> float:
    """The same with freeze frames kept (files in a temporary folder), and the engine's tick, which
    completes the freeze windows, every ``PERIODIC`` s of the frames' clock, as often as it does that."""
    with tempfile.TemporaryDirectory() as folder:
        engine = drives.engine(profiles, freeze_dir=folder)
        on_frame, tick = engine.on_frame, engine.tick
        due = -math.inf
        with Stopwatch() as watch:
            for t, can_id, data, extended in frames:
                on_frame(t, can_id, data, extended, False, False, t)
                if t >= due:
                    due = t + PERIODIC
                    tick(t, t)
            engine.close()
    return rate(len(frames), watch.seconds)


def virtual_bus_rate(frames, filters, threaded: bool) -> float:
    sender = can.Bus("bench-pipeline", interface="virtual", preserve_timestamps=True)
    receiver = can.Bus("bench-pipeline", interface="virtual", can_filters=filters)
    send, recv, message = sender.send, receiver.recv, can.Message
    try:
        with Stopwatch() as watch:
            if threaded:
                thread = threading.Thread(target=lambda: [recv() for _ in range(len(frames))])
                thread.start()
                for t, can_id, data, extended in frames:
                    send(message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended))
                thread.join()
            else:
                for t, can_id, data, extended in frames:
                    send(message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended))
                    recv()
    finally:
        sender.shutdown()
        receiver.shutdown()
    return rate(len(frames), watch.seconds)


def estimator_us_per_step(profile, steps: int) -> float:
    """The state estimator's cost per step (µs), on ``steps`` simulated steps of ``profile``'s drive."""
    tel = DriveSimulator(profile, preset(profile.trajectory, profile).repeat(10), seed=SEED).run(steps)
    samples = [Sample(tel.time[k], tel.current[0, k], tel.speed[0, k], tel.position[0, k], tel.planned_speed[k],
                      tel.voltage[0, k]) for k in range(steps)]
    best = math.inf
    for _ in range(3):
        estimator = StateEstimator(profile)
        update = estimator.update
        with Stopwatch() as watch:
            for sample in samples:
                update(sample)
        best = min(best, watch.seconds)
    return 1e6 * best / steps


def run(quick: bool, freeze: bool = False) -> dict:
    """``freeze``: also with freeze frames kept (``freeze_rate``); the target then holds for both."""
    profiles = drives.eight_drives()
    frames = list(drives.stream(200_000 if quick else 1_000_000))
    bus_frames = frames[:50_000 if quick else 200_000]
    filters = filters_for(Pipeline(profiles, 0.0).decoder.filter_ids())
    # interleaved, best of each: a neighbour's burst of load slows one run, not the comparison
    best = dict.fromkeys(("pipeline", "freeze", "threaded", "one_thread", "one_thread_unfiltered"), 0.0)
    for _ in range(2 if quick else 3):
        best["pipeline"] = max(best["pipeline"], pipeline_rate(profiles, frames))
        if freeze:
            best["freeze"] = max(best["freeze"], freeze_rate(profiles, frames))
        best["threaded"] = max(best["threaded"], virtual_bus_rate(bus_frames, filters, threaded=True))
        best["one_thread"] = max(best["one_thread"], virtual_bus_rate(bus_frames, filters, threaded=False))
        best["one_thread_unfiltered"] = max(best["one_thread_unfiltered"],
                                            virtual_bus_rate(bus_frames, None, threaded=False))
    ratio = best["pipeline"] / best["threaded"]
    figures = {"drives": len(profiles), "frames": len(frames), "pipeline_frames_per_s": round(best["pipeline"]),
               "pipeline_us_per_frame": round(1e6 / best["pipeline"], 3),
               "virtual_bus_frames_per_s": round(best["threaded"]),
               "virtual_bus_one_thread_frames_per_s": round(best["one_thread"]),
               "virtual_bus_one_thread_unfiltered_frames_per_s": round(best["one_thread_unfiltered"]),
               "ratio": round(ratio, 2), "ratio_to_one_thread": round(best["pipeline"] / best["one_thread"], 2),
               "estimator_us_per_step": round(estimator_us_per_step(profiles[0], 3000 if quick else 20_000), 3)}
    passed = ratio >= TARGET_RATIO
    if freeze:
        freeze_ratio = best["freeze"] / best["threaded"]
        figures.update({"with_freeze_frames_per_s": round(best["freeze"]),
                        "with_freeze_us_per_frame": round(1e6 / best["freeze"], 3),
                        "with_freeze_ratio": round(freeze_ratio, 2)})
        passed = passed and freeze_ratio >= TARGET_RATIO
    target = f"pipeline{' (and with freeze frames)' if freeze else ''} >= {TARGET_RATIO:g} x the virtual bus's " \
        "send -> receive rate"
    return result("pipeline", figures, target, passed, quick)
