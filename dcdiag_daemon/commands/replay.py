"""``dcdiag-daemon replay FILE --profiles PATH...``: the live daemon's event engine over a recorded log.

The log's timestamps are the clock: steps, silence, alarm repeats and the
alarm rate bound all run in log time, so a replay says what the daemon
would have said, and when: the same engine (engine.py) makes both.

A freeze file's state header (``….state.json`` beside the ``.log``,
freeze/state.py) is loaded into its drive before the first frame: the drive
then judges from the state the daemon had where the file's frames begin,
and raises what the daemon raised when it did, whatever its detectors
remember from before the file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path

import can
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..alarms import DEFAULT_MAX_RATE, DEFAULT_REPEAT_INTERVAL, AlarmSender
from ..codec import DEFAULT_NODE_ID
from ..core.decision import Transition
from ..core.diagnosis import FaultEvent
from ..drivestate import DriveView
from ..engine import Engine, Observer
from . import LOG_CHANNEL, add_command, check_output_path, seconds
from .check import validate_for_the_bus
from ..errors import DcdiagError, UsageError
from ..exitcodes import EXIT_OK
from ..logclock import LogClock
from ..logfiles import READ_SUFFIXES, WRITE_SUFFIXES, DamagedLog, check_log_path, read_frames
from ..pipeline import Pipeline
from ..profiles import load_profiles
from ..status import describe_event
from ..freeze.recorder import DEFAULT_AFTER, DEFAULT_BEFORE, STATE_FORMAT, FreezeRecorder
from ..freeze.state import StateMismatch, profile_fingerprint, restore
from ..freeze.store import FreezeStore, state_header_name
from ..trace import StepTrace
from ..traceplot import plot_trace

def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "replay", _do_replay, "judge a recorded log as the live daemon would",
        "Feed a recorded log (any format python-can reads: candump .log, .asc, .blf, .csv, .db, "
        ".trc, .mf4 with asammdf, each also .gz) through the daemon's pipeline with the "
        "log's timestamps as its clock.")
    parser.add_argument("file", metavar="FILE", help="recorded log")
    parser.add_argument("--profiles", nargs="+", required=True, metavar="PATH", help="profile files or folders")
    parser.add_argument("--output", metavar="FILE", help="write the alarm frames the daemon would have sent")
    parser.add_argument("--report", metavar="FILE.json", help="write a report per drive")
    parser.add_argument("--trace", metavar="STEPS.csv",
                        help="write one row per step and drive: readings, det A~, eq. 19, verdict, every "
                        "detector's statistic and estimates")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="plot per drive eq. 19 against gamma and each detector's statistic against its "
                        "threshold, faults shaded (needs matplotlib)")
    parser.add_argument("--freeze-dir", metavar="DIR",
                        help="write the freeze frames of every raise into DIR, as the daemon does under its "
                        "state directory (the report names them)")
    parser.add_argument("--freeze-before", type=seconds, default=DEFAULT_BEFORE, metavar="S",
                        help=f"with --freeze-dir: S seconds before each raise (default {DEFAULT_BEFORE:g})")
    parser.add_argument("--freeze-after", type=seconds, default=DEFAULT_AFTER, metavar="S",
                        help=f"with --freeze-dir: S seconds after it (default {DEFAULT_AFTER:g})")
    parser.add_argument("--node-id", type=lambda t: int(t, 0), default=DEFAULT_NODE_ID, metavar="N",
                        help=f"the daemon's node id for the alarm frames (default {DEFAULT_NODE_ID:#x})")


class FaultLog(Observer):
    """Each drive's faults, raised and cleared, in log time: the report's fault lists; the bus's apart."""

    def __init__(self, drives: int):
        self.faults: list[list[dict]] = [[] for _ in range(drives)]
        self.bus_faults: list[dict] = []
        self.first = math.nan

    def on_fault(self, drive: DriveView, event: FaultEvent, now: float) -> None:
        self._note(self.faults[drive.index], event, now, describe_event(drive.profile, event)[1], drive.freeze_file)

    def on_bus_fault(self, bus: str, event: FaultEvent, freeze: str | None, message: str, now: float) -> None:
        self._note(self.bus_faults, event, now, message, freeze)

    def _note(self, faults: list[dict], event: FaultEvent, now: float, message: str, freeze: str | None) -> None:
        if event.transition is Transition.RAISE:
            faults.append({"kind": event.kind.label, "raised": now, "raised_offset": now - self.first,
                           "metric": _json_number(event.value), "cleared": None, "cleared_offset": None,
                           "message": message, "cause": event.cause or None, "freeze": freeze})
            return
        for fault in reversed(faults):
            if fault["kind"] == event.kind.label and fault["cleared"] is None:
                fault["cleared"], fault["cleared_offset"] = now, now - self.first
                break


class Replay:
    """The event engine of one replay, on the log's clock: the daemon's own path, fed from a file."""

    def __init__(self, profiles, node_id: int, transmit=None, max_rate: int = DEFAULT_MAX_RATE,
                 repeat_interval: float = DEFAULT_REPEAT_INTERVAL, observers=()):
        self.profiles = profiles
        self.engine: Engine | None = None  # made at the first frame, whose time is the start
        self.sender = AlarmSender(transmit, node_id, max_rate=max_rate, repeat_interval=repeat_interval)
        self.log = FaultLog(len(profiles))
        self.observers = [self.log, *observers]
        self.first = self.last = math.nan
        self.clock = LogClock()  # a frame stamped far from its neighbours does not move the time
        self.trace: StepTrace | None = None
        self._trace_to = None  # (stream, keep) of a trace to start with the engine
        self._freeze_to = None  # (directory, before, after) of freeze frames to keep
        self._state: tuple[str, dict] | None = None  # (path, content) of a state header to start from
        self.state_note: dict | None = None  # what became of it: the report's "state"

    def trace_steps(self, stream, keep: bool = False) -> None:
        """Trace every step (``trace.StepTrace``) into ``stream`` (or none), keeping the series with ``keep``."""
        self._trace_to = (stream, keep)

    def freeze_frames(self, directory: str, before: float = DEFAULT_BEFORE, after: float = DEFAULT_AFTER) -> None:
        """Keep the freeze frames of every raise in ``directory`` (``freeze/``), as the daemon does."""
        self._freeze_to = (directory, before, after)

    def start_from(self, path: str) -> None:
        """Start the drive a freeze file's state header ``path`` names from the state it holds."""
        try:
            with open(path, encoding="ascii") as f:
                header = json.load(f)
        except (OSError, ValueError) as err:
            raise DcdiagError(f"{path}: not a state header a replay can load ({err})") from None
        if not isinstance(header, dict) or header.get("format") != STATE_FORMAT:
            raise DcdiagError(f"{path}: key 'format' is not {STATE_FORMAT!r}: not a state header of this version")
        self._state = (path, header)

    def _apply_state(self, pipeline: Pipeline) -> None:
        path, header = self._state
        note = {"file": path, "drive": header.get("drive"), "after_step": header.get("after_step"), "applied": False}
        self.state_note = note
        drive = next((d for d in pipeline.drives if (d.profile.name, d.profile.node_id)
                      == (header.get("drive"), header.get("node_id"))), None)
        if drive is None:
            note["why"] = f"no drive {header.get('drive')!r} (node {header.get('node_id')}) in these profiles"
        elif profile_fingerprint(drive.profile) != header.get("profile"):
            note["why"] = f"written with another profile of {drive.profile.name}: the frames are judged alone"
        else:
            try:
                restore(drive, header.get("state"))
                note["applied"] = True
            except (StateMismatch, TypeError, ValueError, AttributeError) as err:
                note["why"] = f"it does not fit this version's drive ({err}): the frames are judged alone"

    @property
    def faults(self) -> list[list[dict]]:
        return self.log.faults

    @property
    def frames(self) -> int:
        return self.engine.pipeline.counts.received if self.engine else 0

    def feed(self, msg: can.Message) -> None:
        """One frame as python-can reads it."""
        self.feed_frame(msg.timestamp, msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame,
                        msg.is_error_frame)

    def feed_frame(self, timestamp: float, can_id: int, data: bytes, is_extended: bool, is_remote: bool,
                   is_error: bool) -> None:
        """One frame as ``candump.read_candump`` yields it; its timestamp, through the log clock, is the time."""
        clock = self.clock
        t = clock.stamp(timestamp, (can_id, data, is_extended, is_remote, is_error))
        if t == t:
            self._judge(t, can_id, data, is_extended, is_remote, is_error)
        if clock.ready:
            for t, frame in clock.ready:
                self._judge(t, *frame)
            clock.ready.clear()

    def finish(self) -> None:
        """The end of the log: the frames the log clock still holds are judged (as outliers), then the
        freeze frames still open are completed with what they have."""
        self.clock.release()
        for t, frame in self.clock.ready:
            self._judge(t, *frame)
        self.clock.ready.clear()
        if self.engine is not None:
            self.engine.close()

    def _judge(self, t: float, can_id: int, data: bytes, is_extended: bool, is_remote: bool, is_error: bool) -> None:
        engine = self.engine
        if engine is None:
            engine = self._start(t)
        self.last = t
        engine.on_frame(t, can_id, data, is_extended, is_remote, is_error, t)
        if self.trace is not None:
            self.trace.observe()
        engine.tick(t, t)

    def _start(self, t: float) -> Engine:
        self.first = self.log.first = t
        pipeline = Pipeline(self.profiles, t)
        if self._state is not None:
            self._apply_state(pipeline)
        freeze = None
        if self._freeze_to is not None:
            directory, before, after = self._freeze_to
            store = FreezeStore(directory, channel=LOG_CHANNEL,
                                warn=lambda text: print(f"warning: {text}", file=sys.stderr))
            store.start()
            freeze = FreezeRecorder(store, self.profiles, pipeline.decoder, before, after,
                                    prefix=os.path.join(directory, ""), max_pending=None)
        self.engine = Engine(pipeline, self.sender, "replay", None, t, self.observers, freeze=freeze)
        self.engine.bus_up(t)
        self.engine.status.bus_state = "replay"
        if self._trace_to is not None:
            self.trace = StepTrace(self._trace_to[0], self.engine.pipeline.drives, keep=self._trace_to[1])
        return self.engine

    def report(self) -> dict:
        views = self.engine.drives() if self.engine else ()
        drives = []
        for index, profile in enumerate(self.profiles):
            d = views[index] if views else None
            drives.append({
                "name": profile.name,
                "node_id": profile.node_id,
                "steps_evaluated": d.steps_judged if d else 0,
                "steps_not_evaluated": d.not_evaluated if d else {},
                "incomplete_steps": d.incomplete_steps if d else 0,
                "lost_steps": d.lost_steps if d else 0,
                "malformed_frames": d.malformed if d else {},
                "minimum_eq19": _json_number(d.minimum) if d else None,
                "minimum_eq19_time": _json_number(d.minimum_time) if d else None,
                "gamma": profile.gamma,
                "faults": self.faults[index],
            })
        counts = asdict(self.engine.pipeline.counts) if self.engine else {}
        error_frames = dict(self.engine.status.error_frames) if self.engine else {}
        return {"first_frame": _json_number(self.first), "last_frame": _json_number(self.last),
                "frames": dict(counts), "error_frames": error_frames,
                "log_clock": {"outliers": self.clock.outliers, "steps_back": self.clock.steps_back,
                              "leaps_forward": self.clock.leaps_forward},
                "state": self.state_note, "bus_faults": self.log.bus_faults,
                "alarms": asdict(self.sender.counts), "drives": drives}


def _fault_lines(faults: list[dict]) -> list[str]:
    lines = []
    for f in faults:
        cleared = f"cleared at +{f['cleared_offset']:.3f} s" if f["cleared"] is not None else "still active"
        cause = f" ({f['cause']})" if f.get("cause") else ""
        kept = f"; freeze frames {f['freeze']}" if f.get("freeze") else ""
        lines.append(f"  {f['kind']} raised at +{f['raised_offset']:.3f} s{cause}, {cleared}{kept}")
    return lines


def _state_line(state: dict) -> str:
    """What became of a freeze file's state header, in a line."""
    if not state["applied"]:
        return f"state header {state['file']} not loaded: {state['why']}"
    where = f"after its step at {state['after_step']:.6f} s" if state["after_step"] is not None else \
        "before the file's first frame"
    return f"state header {state['file']}: {state['drive']} judged on from the daemon's state {where}"


def _eq19_text(value) -> str:
    """An eq. 19 value of the report (a number, "-inf" or None) as the summary prints it."""
    if value is None or value == "inf":  # the least of no value
        return "none (no step judged)"
    if value == "-inf":
        return "-inf (a stalled step)"
    return f"{value:.4f}"


def _json_number(value: float):
    """JSON has no inf or nan: -inf (a stalled step) is written as the string "-inf", nan as null."""
    if value is None or math.isnan(value):
        return None
    return value if math.isfinite(value) else ("-inf" if value < 0 else "inf")


def _do_replay(args: argparse.Namespace) -> int:
    profiles = load_profiles(args.profiles)
    validate_for_the_bus(profiles)  # the pipeline is built at the first frame: its errors come now
    if not Path(args.file).is_file():
        raise UsageError(f"{args.file}: no such file")
    check_log_path(args.file, "log", READ_SUFFIXES)
    if args.output:
        check_log_path(args.output, "--output", WRITE_SUFFIXES)
    for flag in ("output", "report", "trace", "plot"):  # before the work, not after it
        if getattr(args, flag):
            check_output_path(getattr(args, flag), f"--{flag}")
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install 'dcdiag-daemon[plot]'") from None
    try:
        with (can.Logger(args.output) if args.output else nullcontext()) as writer, \
                (open(args.trace, "w", newline="", encoding="utf-8") if args.trace else nullcontext()) as trace:
            replay = Replay(profiles, args.node_id, _writer_transmit(writer, lambda: replay.last) if writer else None)
            if trace is not None or args.plot:
                replay.trace_steps(trace, keep=bool(args.plot))
            if args.freeze_dir:
                replay.freeze_frames(args.freeze_dir, args.freeze_before, args.freeze_after)
            damage = None
            try:
                _run(replay, args.file)
            except DamagedLog as err:
                if err.frames == 0:
                    raise
                damage = err  # judge what could be read, then say where it broke
    except DcdiagError:
        raise
    except (OSError, ValueError, can.CanError) as err:
        raise DcdiagError(f"{args.file}: {err}") from None
    report = replay.report()
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if args.plot and replay.trace is not None:
        try:
            plot_trace(args.plot, replay.trace)
        except (OSError, ValueError) as err:
            raise DcdiagError(f"--plot {args.plot}: {err}") from None
    print("\n".join(summary_lines(report)))
    if damage is not None:
        raise DamagedLog(f"{damage}; judged the {damage.frames} frames before it", damage.frames)
    return EXIT_OK


def _writer_transmit(writer, clock):
    def transmit(can_id: int, data: bytes) -> None:
        writer.on_message_received(can.Message(timestamp=clock(), arbitration_id=can_id, data=data,
                                               is_extended_id=False, channel=LOG_CHANNEL))

    return transmit


def replay_file(replay: Replay, path: str, every: int = 0, progress=None) -> None:
    """Feed every frame of ``path`` (logfiles.read_frames: any format python-can reads), its drive started
    from its state header where it is a freeze file with one.

    A log that breaks (DamagedLog) has what it held before judged first.
    """
    header = os.path.join(os.path.dirname(path), state_header_name(os.path.basename(path)))
    if path.endswith(".log") and os.path.isfile(header):
        replay.start_from(header)
    feed = replay.feed_frame
    try:
        for n, frame in enumerate(read_frames(path), 1):
            feed(*frame)
            if every and n % every == 0:
                progress(n)
    finally:
        replay.finish()


def _run(replay: Replay, path: str) -> None:
    show = sys.stderr.isatty()
    progress = Progress(TextColumn("replaying"), BarColumn(), TextColumn("{task.completed:,.0f} frames"),
                        TimeElapsedColumn(), transient=True, disable=not show)
    with progress:
        task = progress.add_task("replay", total=None)
        replay_file(replay, path, 20_000 if show else 0, lambda n: progress.update(task, completed=n))


def summary_lines(report: dict) -> list[str]:
    """The report as replay prints it: times to the microsecond of candump, eq. 19 to gamma's digits and one more."""
    first, last = report["first_frame"], report["last_frame"]
    lines = [f"{report['frames'].get('received', 0)} frames, {last - first:.6f} s of log from {first:.6f} s"]
    if report.get("state") is not None:
        lines.append(_state_line(report["state"]))
    if report.get("bus_faults"):
        lines.append("the bus:")
        lines += _fault_lines(report["bus_faults"])
    for d in report["drives"]:
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(d["steps_not_evaluated"].items())) or "none"
        lines.append(f"{d['name']} (node {d['node_id']}): {d['steps_evaluated']} steps evaluated, "
                     f"not evaluated: {skipped}; min eq. 19 {_eq19_text(d['minimum_eq19'])} (gamma {d['gamma']:g})")
        lines += _fault_lines(d["faults"])
        if not d["faults"]:
            lines.append("  no fault")
    return lines
