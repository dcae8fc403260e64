"""Frames/s through decode -> step assembly -> judging -> decision, beside the virtual bus's own rate.

The pipeline is fed in process through the daemon's event engine, as the
daemon's receive loop feeds it, with no bus, in the configuration the target
of issues 12 and 17 names: every drive runs its state estimator and every
online estimate (the benchmark refuses to run otherwise), and freeze frames
are kept (each frame into its drive's ring, files in a temporary folder, the
engine's tick every ``PERIODIC`` s of the frames' clock).  The same without
freeze frames is given beside it, and what each per-step component of one
drive costs (``component_us_per_step``).  Beside it, on the same frames,
python-can's ``virtual`` bus as the daemon uses it: one thread builds each frame as a ``can.Message`` and sends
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
from dcdiag_daemon.core.diagnosis import DriveDiagnosis
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import preset
from dcdiag_daemon.pipeline import Pipeline

from . import drives
from .common import Stopwatch, rate, result
from .drives import SEED

TARGET_RATIO = 10.0


def pipeline_rate(profiles, frames, freeze: bool) -> float:
    """Frames/s through the engine, ticked every ``PERIODIC`` s of the frames' clock as the daemon ticks it;
    ``freeze``: with freeze frames kept (files in a temporary folder; the tick completes their windows)."""
    with tempfile.TemporaryDirectory() as folder:
        engine = drives.engine(profiles, freeze_dir=folder if freeze else None)
        require_every_estimate(engine.pipeline)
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


def per_step_estimates(diagnosis: DriveDiagnosis) -> dict:
    """The per-step components of one drive's diagnosis beside its detectors, by name; None where one
    does not run."""
    return {"state_estimator": diagnosis.estimator, "electrical_estimate": diagnosis.electrical}


def require_every_estimate(pipeline: Pipeline) -> None:
    """The target's configuration: every drive runs the state estimator and every online estimate."""
    for drive in pipeline.drives:
        missing = [name for name, part in per_step_estimates(drive.diagnosis).items() if part is None]
        if missing:
            raise SystemExit(f"bench pipeline: drive {drive.profile.name} runs without {', '.join(missing)} "
                             "(a profile without frames.voltage?): not the configuration of the target")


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


def component_us_per_step(profile, steps: int, repeats: int = 3) -> dict:
    """What each per-step component of one drive costs (µs a step), on ``steps`` simulated steps of
    ``profile``'s drive: each estimate alone (``per_step_estimates``), and the whole diagnosis of a step
    (estimates, detectors, debouncers: ``DriveDiagnosis.observe``).  Interleaved, best of ``repeats``."""
    tel = DriveSimulator(profile, preset(profile.trajectory, profile).repeat(10), seed=SEED).run(steps)
    samples = [Sample(float(tel.time[k]), float(tel.current[0, k]), float(tel.speed[0, k]),
                      float(tel.position[0, k]), float(tel.planned_speed[k]), float(tel.voltage[0, k]))
               for k in range(steps)]
    names = [*per_step_estimates(DriveDiagnosis(profile, 0.0)), "diagnosis"]
    best = dict.fromkeys(names, math.inf)
    for _ in range(repeats):
        for name in names:
            diagnosis = DriveDiagnosis(profile, 0.0)  # each component fresh, as a drive starts
            part = diagnosis if name == "diagnosis" else per_step_estimates(diagnosis)[name]
            feed = part.observe if name == "diagnosis" else part.update
            with Stopwatch() as watch:
                for sample in samples:
                    feed(sample)
            best[name] = min(best[name], watch.seconds)
    return {name: round(1e6 * seconds / steps, 3) for name, seconds in best.items()}


def run(quick: bool) -> dict:
    profiles = drives.eight_drives()
    frames = list(drives.stream(200_000 if quick else 1_000_000))
    bus_frames = frames[:50_000 if quick else 200_000]
    filters = filters_for(Pipeline(profiles, 0.0).decoder.filter_ids())
    # interleaved, best of each: a neighbour's burst of load slows one run, not the comparison
    best = dict.fromkeys(("pipeline", "no_freeze", "threaded", "one_thread", "one_thread_unfiltered"), 0.0)
    for _ in range(2 if quick else 3):
        best["pipeline"] = max(best["pipeline"], pipeline_rate(profiles, frames, freeze=True))
        best["no_freeze"] = max(best["no_freeze"], pipeline_rate(profiles, frames, freeze=False))
        best["threaded"] = max(best["threaded"], virtual_bus_rate(bus_frames, filters, threaded=True))
        best["one_thread"] = max(best["one_thread"], virtual_bus_rate(bus_frames, filters, threaded=False))
        best["one_thread_unfiltered"] = max(best["one_thread_unfiltered"],
                                            virtual_bus_rate(bus_frames, None, threaded=False))
    ratio = best["pipeline"] / best["threaded"]
    steps_per_frame = len(profiles) / (2 * len(profiles) + 1)  # a step of each drive: SYNC and two PDOs
    components = component_us_per_step(profiles[0], 3000 if quick else 20_000)
    figures = {"drives": len(profiles), "frames": len(frames), "freeze_frames": True,
               "pipeline_frames_per_s": round(best["pipeline"]),
               "pipeline_us_per_frame": round(1e6 / best["pipeline"], 3),
               "virtual_bus_frames_per_s": round(best["threaded"]),
               "ratio": round(ratio, 2), "ratio_to_one_thread": round(best["pipeline"] / best["one_thread"], 2),
               "without_freeze_frames_per_s": round(best["no_freeze"]),
               "without_freeze_us_per_frame": round(1e6 / best["no_freeze"], 3),
               "without_freeze_ratio": round(best["no_freeze"] / best["threaded"], 2),
               "virtual_bus_one_thread_frames_per_s": round(best["one_thread"]),
               "virtual_bus_one_thread_unfiltered_frames_per_s": round(best["one_thread_unfiltered"]),
               "component_us_per_step": components,
               "component_us_per_frame": {name: round(us * steps_per_frame, 3) for name, us in components.items()}}
    target = f"pipeline with every drive's state estimator and online estimates and freeze frames on >= " \
        f"{TARGET_RATIO:g} x the virtual bus's send -> receive rate"
    return result("pipeline", figures, target, ratio >= TARGET_RATIO, quick)
