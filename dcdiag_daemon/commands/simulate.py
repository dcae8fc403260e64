"""``dcdiag-daemon simulate PROFILE...``: simulated drives onto a bus or into a log file."""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time

import can

from ..bus import BUS_FLAG_DESTS, add_bus_arguments, open_bus, settings_from_args
from ..core.faults import CATALOGUE, FaultSpecError, parse_fault
from ..core.trajectory import PRESETS
from . import LOG_CHANNEL, add_command, check_output_path
from ..errors import UsageError
from ..exitcodes import EXIT_FAILURE, EXIT_OK
from ..logfiles import WRITE_SUFFIXES, check_log_path
from ..profiles import load_profiles
from ..simulated_frames import SimulatedDrive, common_step, frames
from .check import validate_for_the_bus



def add_subparser(subparsers) -> None:
    catalogue = "\n".join(f"  {name:24} {text}" for name, text in CATALOGUE.items())
    trajectories = "\n".join(f"  {name:10} {text}" for name, text in PRESETS.items())
    parser = add_command(
        subparsers, "simulate", _do_simulate, "play simulated drives onto a bus or into a log file",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The core's simulator plays each profile's drive along its trajectory and emits the "
        "frames of the profile's layout (and SYNC) at the profile's step: in real time on a bus, or as "
        "fast as possible into a log file whose format follows its suffix (.log candump, .asc, .blf).",
        epilog=f"fault specs, [DRIVE=]KIND[:SEVERITY][@START[-END]] (no DRIVE: every drive):\n{catalogue}\n\n"
        f"trajectories:\n{trajectories}")
    parser.add_argument("profiles", nargs="+", metavar="PROFILE", help="profile file or folder")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC", help="inject a fault (repeatable)")
    parser.add_argument("--duration", type=float, required=True, metavar="S", help="seconds to simulate")
    parser.add_argument("--seed", type=int, metavar="N", help="seed the sensor noise: the same seed, the same frames")
    parser.add_argument("--trajectory", choices=sorted(PRESETS), help="override every profile's trajectory")
    parser.add_argument("--output", metavar="FILE",
                        help="write a log file (.log, .asc, .blf, .csv, .trc, .mf4 with asammdf; each also .gz), not the bus; without it, the frames go to the "
                        "bus of the flags below or python-can's configuration, in real time")
    add_bus_arguments(parser)


def parse_faults(specs: list[str], names: list[str]) -> dict[str, list]:
    """Drive name -> its faults; raises FaultSpecError naming the spec."""
    faults: dict[str, list] = {name: [] for name in names}
    for spec in specs:
        drive, sep, rest = spec.partition("=")
        if sep and drive not in faults:
            raise FaultSpecError(f"fault {spec!r}: no drive {drive!r}; the drives are {', '.join(names)}")
        fault = parse_fault(rest if sep else spec)
        for name in [drive] if sep else names:
            faults[name].append(fault)
    return faults


def _do_simulate(args: argparse.Namespace) -> int:
    profiles = load_profiles(args.profiles)
    validate_for_the_bus(profiles)
    faults = parse_faults(args.fault, [p.name for p in profiles])
    drives = [SimulatedDrive(p, tuple(faults[p.name]), args.trajectory) for p in profiles]
    common_step(drives)
    if args.output:
        check_log_path(args.output, "--output", WRITE_SUFFIXES)
        check_output_path(args.output, "--output")
    if not args.duration > 0:
        raise UsageError(f"--duration must be positive, got {args.duration:g}")
    if args.output and any(name in vars(args) for name in BUS_FLAG_DESTS):
        raise UsageError("--output writes a log file, and the bus flags (-c/--channel, -i/--interface, ...) "
                         "name a bus: give the one or the other")
    settings = None if args.output else settings_from_args(args)
    try:
        if settings is not None:
            return _to_bus(drives, args, settings)
        return _to_file(drives, args)
    except (can.CanError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILURE


def _message(t, can_id, data, extended, channel):
    return can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended, channel=channel)


def _to_file(drives, args) -> int:
    count = 0
    with can.Logger(args.output) as writer:
        for t, can_id, data, extended in frames(drives, args.duration, args.seed):
            writer.on_message_received(_message(t, can_id, data, extended, LOG_CHANNEL))
            count += 1
    print(f"wrote {count} frames, {args.duration:g} s of {len(drives)} drives, to {args.output}")
    return EXIT_OK


def _to_bus(drives, args, settings) -> int:
    bus = open_bus(settings, [])
    start = time.time() + 0.5  # time for the first chunk
    stop = threading.Event()
    try:
        count = play(frames(drives, args.duration, args.seed, t0=start), bus, stop)
    except KeyboardInterrupt:
        stop.set()
        count = 0
    finally:
        bus.shutdown()
    print(f"sent {count} frames of {len(drives)} drives on {settings.describe()}")
    return EXIT_OK


def play(source, bus, stop: threading.Event, ahead: int = 4) -> int:
    """Send timestamped frames at their times; a thread simulates ahead so sending keeps time."""
    chunks: queue.Queue = queue.Queue(maxsize=ahead)

    def produce():
        chunk = []
        for frame in source:
            chunk.append(frame)
            if len(chunk) >= 500 or stop.is_set():
                chunks.put(chunk)
                chunk = []
                if stop.is_set():
                    break
        chunks.put(chunk)
        chunks.put(None)

    producer = threading.Thread(target=produce, name="simulate", daemon=True)
    producer.start()
    count = 0
    while (chunk := chunks.get()) is not None and not stop.is_set():
        for t, can_id, data, extended in chunk:
            delay = t - time.time()
            if delay > 0 and stop.wait(delay):
                break
            bus.send(_message(t, can_id, data, extended, None))
            count += 1
    stop.set()
    return count
