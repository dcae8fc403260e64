"""identify: how long 30 s of log take, and how well the simulator's true motors are found.

``run`` (the benchmark of ``python -m bench identify``): a 30 s cnc log of
the x axis, written by ``simulate``'s encoder as candump .log, read and
identified as the command does (decode, assemble, judge, fit); target under
5 s on one core.

``python -m bench.identify --accuracy [--runs N] [--workers W]``: the
figures of docs/identify.md, N seeded runs (default 100, issue 18's count)
of 30 s of cnc for each of five motors (the three example profiles and two
of other sizes), the telemetry quantised to the shipped DBC's resolution as
a log carries it, on W processes (default 2) at nice 10: per parameter the
mean error and its range, the share within the issue's target (R, kE = kM
+-3 %, L, J, kfr +-10 %), the median 95 % half-width and the share of runs
whose 95 % interval holds the true value (target >= 90 %).

``--motors servo-100W,drive-1kW``: the accuracy table of those motors only.
``--rounding [--runs N]``: kfr of the 100 W servo with its friction current at
nominal speed at 0.85, 1 and 1.15 of the current signal's resolution (what
limits kfr on that drive: docs/identify.md).

``--cruise``: each motor's "cruise" preset, its held stretch alone (one
speed: J must come out not identifiable) and whole (six loads within one
held stretch: the mechanical fit's misfit).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import can
import numpy as np

from dcdiag_daemon.codec import SHIPPED_DRIVES
from dcdiag_daemon.commands.identify import read_steps, resolution
from dcdiag_daemon.core.estimator import Resolution
from dcdiag_daemon.core.identification import PARAMETERS, Steps, identify
from dcdiag_daemon.core.profile import DriveProfile, Limits, MotorParameters
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import preset
from dcdiag_daemon.profiles import load_profile
from dcdiag_daemon.simulated_frames import SimulatedDrive, frames

from .common import Stopwatch, result

SECONDS = 30.0
TARGET = 5.0
TARGETS = {"R": 0.03, "L": 0.10, "kE": 0.03, "kM": 0.03, "J": 0.10, "kfr": 0.10}
COVERAGE_TARGET = 0.90
BATCH = 10
"""Seeded runs simulated at once by one worker: the simulator's per-step cost is shared over a batch."""
RESOLUTION = {"current": 0.01, "speed": 1e-4, "voltage": 0.01}  # the shipped DBC's signals
SIGNALS = Resolution(**RESOLUTION)


def run(quick: bool) -> dict:
    """The timing, on one core: this process pinned to the first CPU it may use."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    profile = load_profile(SHIPPED_DRIVES / "x-axis.yaml")
    with tempfile.TemporaryDirectory() as folder:
        log = str(Path(folder) / "cnc.log")
        with can.Logger(log) as writer:
            for t, can_id, data, extended in frames([SimulatedDrive(profile)], SECONDS, seed=1):
                writer.on_message_received(can.Message(timestamp=t, arbitration_id=can_id, data=data,
                                                       is_extended_id=extended, channel="vcan0"))
        with Stopwatch() as read:
            steps = read_steps(log, profile)
        with Stopwatch() as fitting:
            identify(steps, profile, resolution(profile))
    total = read.seconds + fitting.seconds
    return result("identify", {"log_seconds": SECONDS, "read_s": round(read.seconds, 3),
                               "identify_s": round(fitting.seconds, 3), "total_s": round(total, 3)},
                  f"{SECONDS:g} s of log identified in under {TARGET:g} s", total < TARGET, quick)


def motors():
    """The three example profiles and two of other sizes (a 100 W servo and a 1 kW drive)."""
    examples = [load_profile(SHIPPED_DRIVES / f"{n}.yaml") for n in ("x-axis", "y-axis", "z-axis")]
    x = examples[0]
    servo = replace(x, name="servo-100W", motor=MotorParameters(R=2.4, L=3.6e-3, kE=0.06, kM=0.06, J=3e-5,
                                                                kfr=2e-6),
                    nominal_speed=300.0, nominal_voltage=48.0, limits=Limits(current=10.0, voltage=48.0, speed=400.0))
    large = replace(x, name="drive-1kW", motor=MotorParameters(R=0.25, L=2.5e-3, kE=0.9, kM=0.9, J=2.5e-2,
                                                               kfr=4e-3),
                    nominal_speed=120.0, nominal_voltage=140.0, limits=Limits(current=30.0, voltage=150.0, speed=160.0))
    return examples + [servo, large]


def quantised(values: np.ndarray, resolution: float) -> np.ndarray:
    return np.round(values / resolution) * resolution


def _identify_batch(task: tuple[DriveProfile, list[int]]) -> list[dict[str, tuple[float, float]]]:
    """Simulate the seeded runs ``seeds`` of ``profile``'s motor and identify each: name -> (value, half-width)."""
    profile, seeds = task
    cycle = preset("cnc", profile)
    trajectory = cycle.repeat(int(math.ceil(SECONDS / cycle.duration)) + 1)
    n = int(round(SECONDS / profile.step))
    tel = DriveSimulator(profile, trajectory, runs=len(seeds), seed=seeds).run(n)
    out = []
    for r in range(len(seeds)):
        steps = Steps(tel.time, quantised(tel.current[r], RESOLUTION["current"]),
                      quantised(tel.speed[r], RESOLUTION["speed"]), tel.planned_speed,
                      quantised(tel.voltage[r], RESOLUTION["voltage"]), np.ones(n, dtype=bool))
        found = identify(steps, profile, SIGNALS)
        out.append({e.name: (e.value, e.half_width) for e in found.estimates})
    return out


def _nice() -> None:
    os.nice(10)


def accuracy(runs: int, workers: int, seed: int = 0, profiles: list[DriveProfile] | None = None,
             parameters: tuple[str, ...] = PARAMETERS) -> list[str]:
    lines = ["| motor | parameter | mean error | error range | within target | median 95 % half-width "
             "| 95 % interval holds the truth |", "|---|---|---|---|---|---|---|"]
    profiles = motors() if profiles is None else profiles
    tasks = [(i, list(range(seed + first, seed + min(first + BATCH, runs))))
             for first in range(0, runs, BATCH) for i in range(len(profiles))]  # the motors abreast
    results = []
    with ProcessPoolExecutor(max_workers=workers, initializer=_nice) as pool:
        for (i, seeds), batch in zip(tasks, pool.map(_identify_batch, [(profiles[i], s) for i, s in tasks])):
            results.append(batch)
            print(f"{profiles[i].name}: seeds {seeds[0]}-{seeds[-1]} done", file=sys.stderr, flush=True)
    missed = []
    for i, profile in enumerate(profiles):
        found = [one for (index, _), batch in zip(tasks, results) if index == i for one in batch]
        for p in parameters:
            truth = getattr(profile.motor, p)
            err = np.array([f[p][0] / truth - 1.0 for f in found])
            half = np.array([f[p][1] / truth for f in found])
            held = float(np.mean(np.abs(err) <= half))
            if held < COVERAGE_TARGET:
                missed.append(f"{profile.name} {p} ({100 * held:.0f} %)")
            lines.append(f"| {profile.name} | {p} | {100 * err.mean():+.2f} % | {100 * err.min():+.2f} to "
                         f"{100 * err.max():+.2f} % | "
                         f"{np.mean(np.abs(err) <= TARGETS[p]) * 100:.0f} % | {100 * np.median(half):.3g} % | "
                         f"{100 * held:.0f} % |")
    lines.append(f"\n{runs} runs per motor; the interval holds the truth in fewer than {100 * COVERAGE_TARGET:.0f} % "
                 f"of them for: {', '.join(missed) if missed else 'none'}")
    return lines


def rounding_servos() -> list[DriveProfile]:
    """The 100 W servo with its friction current at nominal speed, kfr*omega_nom/kM, at 0.85, 1 and 1.15 of the
    current signal's resolution (0.0085, 0.01 and 0.0115 A, each read as 0.01 A at every cruise)."""
    servo = motors()[3]
    m = servo.motor
    return [replace(servo, name=f"servo-100W kfr {share * m.kfr:.3g}", motor=replace(m, kfr=share * m.kfr))
            for share in (0.85, 1.0, 1.15)]


def cruise(seed: int = 5) -> list[str]:
    """Each motor's "cruise" preset identified twice: its held stretch alone (from 0.5 s after the ramp to the
    stop: one speed, six loads) and whole (with the ramps): what is written, J's verdict, the fits' residuals."""
    lines = ["| motor | log | mechanical residual / allowed | written by --write | J |", "|---|---|---|---|---|"]
    for profile in motors():
        trajectory = preset("cruise", profile)
        n = int(round(trajectory.duration / profile.step))
        tel = DriveSimulator(profile, trajectory, seed=seed).run(n)
        whole = Steps(tel.time, quantised(tel.current[0], RESOLUTION["current"]),
                      quantised(tel.speed[0], RESOLUTION["speed"]), tel.planned_speed,
                      quantised(tel.voltage[0], RESOLUTION["voltage"]), np.ones(n, dtype=bool))
        held = np.nonzero(np.isclose(tel.planned_speed, profile.nominal_speed))[0]
        cut = slice(held[0] + int(round(0.5 / profile.step)), held[-1])
        stretch = Steps(*(getattr(whole, f)[cut] for f in ("time", "current", "speed", "planned_speed", "voltage",
                                                           "continuous")))
        for label, steps in ((f"held {len(stretch) * profile.step:.1f} s", stretch),
                             (f"whole {len(whole) * profile.step:.1f} s", whole)):
            found = identify(steps, profile, SIGNALS)
            j = found.estimate("J")
            why = j.reason.removeprefix("J: ").split(":")[0]
            verdict = "identified" if j.identified else f"NOT identifiable: {why}"
            lines.append(f"| {profile.name} | {label} | {found.mechanical.normalised_rms:.2f} | "
                         f"{', '.join(sorted(found.identified())) or 'nothing'} | {verdict} |")
    return lines


def detection(runs: int) -> list[str]:
    """The detection table of the true x axis against that of a profile 30 % off, identified and recalibrated."""
    from dcdiag_daemon.core.calibration import calibrate
    from dcdiag_daemon.parallel import default_workers, process_pool

    true = load_profile(SHIPPED_DRIVES / "x-axis.yaml")
    m = true.motor
    off = replace(true, motor=MotorParameters(R=1.3 * m.R, L=0.7 * m.L, kE=1.3 * m.kE, kM=0.7 * m.kM, J=1.3 * m.J,
                                              kfr=0.7 * m.kfr))
    cycle = preset("cnc", true)
    n = int(round(SECONDS / true.step))
    tel = DriveSimulator(true, cycle.repeat(int(math.ceil(SECONDS / cycle.duration)) + 1), seed=1).run(n)
    steps = Steps(tel.time, quantised(tel.current[0], RESOLUTION["current"]), quantised(tel.speed[0], RESOLUTION["speed"]),
                  tel.planned_speed, quantised(tel.voltage[0], RESOLUTION["voltage"]), np.ones(n, dtype=bool))
    found = identify(steps, off, SIGNALS)
    identified = replace(off, motor=replace(off.motor, **found.identified()))
    pool = process_pool(default_workers())
    tables = [calibrate(p, runs=runs, seed=0, run_batches=pool) for p in (true, identified)]
    lines = [f"gamma: true profile {tables[0].gamma:.4g}, identified {tables[1].gamma:.4g}; identified motor: "
             + ", ".join(f"{k} {v / getattr(m, k) - 1:+.2%}" for k, v in found.identified().items()), "",
             "| fault | rate, true profile | rate, identified profile | difference |", "|---|---|---|---|"]
    worst = 0.0
    for a, b in zip(tables[0].rows, tables[1].rows):
        worst = max(worst, abs(a.rate - b.rate))
        lines.append(f"| {a.name} | {100 * a.rate:.0f} % | {100 * b.rate:.0f} % | {100 * (b.rate - a.rate):+.0f} points |")
    lines.append(f"\nlargest difference: {100 * worst:.0f} points")
    return lines


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m bench.identify")
    parser.add_argument("--accuracy", action="store_true", help="seeded runs per motor: docs/identify.md's table")
    parser.add_argument("--runs", type=int, default=100, metavar="N", help="seeded runs per motor (default 100)")
    parser.add_argument("--workers", type=int, default=2, metavar="W", help="processes, at nice 10 (default 2)")
    parser.add_argument("--motors", metavar="NAMES", help="comma-separated motor names for --accuracy (default all: "
                        + ", ".join(p.name for p in motors()) + ")")
    parser.add_argument("--rounding", action="store_true", help="kfr of the 100 W servo whose friction current is "
                        "0.85, 1 and 1.15 of the current's resolution: docs/identify.md's rounding table")
    parser.add_argument("--cruise", action="store_true", help="the cruise preset per motor: docs/identify.md's "
                        "cruise table")
    parser.add_argument("--detection", type=int, metavar="N", help="calibrate's N runs for the true and the "
                        "identified profile: the detection tables of docs/identify.md")
    args = parser.parse_args()
    if args.detection:
        print("\n".join(detection(args.detection)))
    elif args.cruise:
        print("\n".join(cruise()))
    elif args.rounding:
        print("\n".join(accuracy(args.runs, args.workers, profiles=rounding_servos(), parameters=("kfr",))))
    elif args.accuracy:
        started = time.perf_counter()
        chosen = None
        if args.motors:
            names = args.motors.split(",")
            chosen = [p for p in motors() if p.name in names]
            unknown = sorted(set(names) - {p.name for p in chosen})
            if unknown:
                parser.error(f"--motors: no motor named {', '.join(unknown)}; expected some of "
                             + ", ".join(p.name for p in motors()))
        print("\n".join(accuracy(args.runs, args.workers, profiles=chosen)))
        print(f"{time.perf_counter() - started:.0f} s; load average {os.getloadavg()[0]:.1f}", file=sys.stderr)
    else:
        print(run(False))
