"""``dcdiag-daemon identify LOG --profile PROFILE``: the motor's parameters from a recorded run.

The log is read as ``replay`` reads it (every format it reads), its frames
decoded and assembled into steps by the daemon's own pipeline with the
profile's layout, and judged on the way: a log in which the daemon raises a
fault (a jam, a stall) is no run of a serviceable drive and is refused.
The steps go to ``core.identification``; ``--write`` puts the identified
values, and only those, into the profile's ``motor:`` section.
"""

from __future__ import annotations

import argparse
import json
import math
import textwrap
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import can

from ..codec import DEFAULT_NODE_ID, load_dbc
from ..core.decision import FaultKind, Transition
from ..core.estimator import Resolution
from ..core.identification import PARAMETERS, Identification, IdentificationError, Steps, identify, predict
from ..core.profile import DriveProfile
from ..errors import DataError, UsageError
from ..exitcodes import EXIT_OK
from ..logfiles import READ_SUFFIXES, check_log_path
from ..engine import Observer
from ..profile_edit import rewrite_value, write_checked
from ..profiles import load_profile
from ..units import parse_quantity
from . import add_command
from .replay import Replay, replay_file

COMMENT_MARKER = "# Identified by `dcdiag-daemon identify`"
COMMENT_WIDTH = 96
WRITE_UNITS = {"R": "ohm", "L": "mH", "kE": "V*s/rad", "kM": "Nm/A", "J": "kg*m^2", "kfr": "N*m*s/rad"}
SCALE = {"L": 1e3}  # SI value times this in the unit written
QUANTITY = {"R": "resistance", "L": "inductance", "kE": "torque constant", "kM": "torque constant",
            "J": "inertia", "kfr": "friction"}


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "identify", _do_identify, "estimate a drive's motor parameters from a recorded run",
        "Estimate R, L, kE, kM, J and kfr of a serviceable drive by least squares over a recorded "
        "log (any format replay reads), on the electrical and mechanical equations of the paper's model, each "
        "with its 95 %% interval and a verdict; --write puts the identified values into the profile.")
    parser.add_argument("log", metavar="LOG", help="recorded log of the drive moving")
    parser.add_argument("--profile", required=True, metavar="PROFILE", help="the drive's profile (.yaml)")
    parser.add_argument("--node", type=lambda t: int(t, 0), metavar="N",
                        help="the drive's node id in the log, if not the profile's")
    parser.add_argument("--write", action="store_true",
                        help="write the identified values into the profile's motor: section, with a comment")
    parser.add_argument("--report", metavar="FILE.json", help="write the identification as JSON")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="plot measured and model-predicted current and speed, and the residuals")


REFUSED = (FaultKind.MEASURING_SYSTEM, FaultKind.LIMIT_EXCEEDED)
"""Faults that refuse a log: they judge the sensors and the drive's limits.  The others judge the drive
against the very motor values being identified, which may be far off; a jam is found as a stall
(``core.identification.longest_stall``)."""


class Refusals(Observer):
    """The raises of the faults that refuse a log, with their time from the first frame."""

    def __init__(self):
        self.raised: list[tuple[float, str]] = []
        self.first = math.nan

    def on_fault(self, drive, event, now: float) -> None:
        if event.transition is Transition.RAISE and event.kind in REFUSED:
            self.raised.append((now - self.first, f"{event.kind.label}, metric {event.value:.4g}"))


class StepRecorder(Replay):
    """replay of one drive (its log clock, its engine), with every assembled step kept."""

    def __init__(self, profile: DriveProfile):
        self.refusals = Refusals()
        super().__init__([profile], DEFAULT_NODE_ID, observers=[self.refusals])

    def _start(self, t: float):
        engine = super()._start(t)
        engine.pipeline.drives[0].samples = []
        self.refusals.first = t
        return engine

    @property
    def drive(self):
        return self.engine.pipeline.drives[0] if self.engine else None


def with_node(profile: DriveProfile, node: int | None) -> DriveProfile:
    """The profile as the drive at node ``node`` (its frames' ids moved with it)."""
    if node is None or node == profile.node_id:
        return profile
    if not 1 <= node <= 127:
        raise UsageError(f"--node must be a CANopen node id from 1 to 127, got {node}")
    layout = profile.frames
    if layout is None or layout.id_offset != profile.node_id:
        raise UsageError(f"--node needs a layout whose ids follow the node id (id_offset: node_id); "
                         f"{profile.source} has id_offset {layout.id_offset if layout else None}")
    return replace(profile, node_id=node, frames=replace(layout, id_offset=node))


def resolution(profile: DriveProfile) -> Resolution:
    """The steps of the current, speed and voltage signals in the profile's DBC (voltage 0 without one)."""
    layout = profile.frames
    db = load_dbc(layout.dbc)

    def step(ref) -> float:
        return abs(float(db.get_message_by_name(ref.message).get_signal_by_name(ref.signal).scale))

    return Resolution(current=step(layout.current), speed=step(layout.speed),
                      voltage=step(layout.voltage) if layout.voltage is not None else 0.0)


def read_steps(path: str, profile: DriveProfile) -> Steps:
    """The log's steps of ``profile``'s drive; IdentificationError when they cannot be identified from."""
    recorder = StepRecorder(profile)
    replay_file(recorder, path)
    drive = recorder.drive
    if drive is None:
        raise IdentificationError(f"{path}: no frames in the log")
    if drive.malformed.get("non_finite"):
        raise IdentificationError(f"{path}: {drive.malformed['non_finite']} frames of {profile.name} carry readings "
                                  "that are not finite numbers (nan, inf): a drive that sends them is not a "
                                  "serviceable drive to identify")
    if not drive.samples:
        ids = sorted(recorder.engine.pipeline.decoder.routes)
        raise IdentificationError(f"{path}: none of {profile.name}'s frames (ids "
                                  f"{', '.join(f'{i & 0x1FFFFFFF:#x}' for i in ids)}) make a complete step; "
                                  "is the node id right (--node)?")
    if recorder.refusals.raised:
        when, what = recorder.refusals.raised[0]
        raise IdentificationError(f"{path}: the daemon raises a fault in this log at +{when:.3f} s ({what}): "
                                  "identify needs a run of a serviceable drive")
    return Steps.from_samples(drive.samples)


# ---------------------------------------------------------------------------
# Text


def _number(value: float, name: str) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value * SCALE.get(name, 1.0):.4g}"


def result_lines(result: Identification, profile: DriveProfile) -> list[str]:
    lines = [f"{profile.source}: {profile.name} (node {profile.node_id}): {result.steps} steps, "
             f"{result.duration:.3g} s, {result.windows} windows of {result.window_time * 1e3:g} ms"]
    header = ["parameter", "identified", "95 % interval", "profile", "change", "verdict"]
    rows = [header]
    for e in result.estimates:
        unit = WRITE_UNITS[e.name]
        interval = f"+-{_number(e.half_width, e.name)}" if math.isfinite(e.half_width) else "-"
        change = (f"{100 * (e.value / e.profile_value - 1):+.1f} %"
                  if math.isfinite(e.value) and e.profile_value else "-")
        verdict = "identified" if e.identified else "NOT identifiable"
        rows.append([f"{e.name} ({unit})", _number(e.value, e.name), interval, _number(e.profile_value, e.name),
                     change, verdict + " (= kE, assumed)" if e.name == "kM" else verdict])
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    for n, r in enumerate(rows):
        lines.append("  " + "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     .rstrip())
        if n == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    for e in result.estimates:
        if not e.identified:
            lines.extend(textwrap.wrap(f"{e.name}: {e.reason}", 100, initial_indent="  ", subsequent_indent="    "))
    if result.electrical is not None:
        lines.append(f"  electrical residual rms {result.electrical.residual_rms:.3g} V; the channels' accuracies "
                     f"allow {result.electrical_allowed_rms:.3g} V (ratio {result.electrical.normalised_rms:.2f})")
    lines.append(f"  mechanical residual rms {result.mechanical.residual_rms:.3g} rad/s^2; the channels' accuracies "
                 f"allow {result.mechanical_allowed_rms:.3g} rad/s^2 (ratio {result.mechanical.normalised_rms:.2f})")
    loads = result.loads
    for load in loads if len(loads) <= 3 else ():
        lines.append(f"  a load of {load.torque:.3g} +- {load.half_width:.2g} N*m from +{load.start:.3f} s to "
                     f"+{load.end:.3f} s (a stretch of held command)")
    if len(loads) > 3:
        torques = [d.torque for d in loads]
        lines.append(f"  loads of {min(torques):.3g} to {max(torques):.3g} N*m over {len(loads)} stretches of held "
                     f"command, the first from +{loads[0].start:.3f} s (the report lists them)")
    for note in ("kM is not measured but taken equal to kE (SI units: one flux makes the voltage and the torque); "
                 "J and kfr rest on it: a drive whose kM differs has them off by kE/kM",
                 "friction is viscous only (kfr, the paper's eq. 3): the model has no Coulomb (dry) friction term, so "
                 "none is estimated; a drive's dry friction shows in the loads found and the mechanical residual"):
        lines.extend(textwrap.wrap(note, 100, initial_indent="  ", subsequent_indent="    "))
    return lines


def report_json(result: Identification, profile: DriveProfile) -> dict:
    def number(v: float):
        return v if math.isfinite(v) else None

    return {
        "profile": profile.source, "drive": profile.name, "node_id": profile.node_id,
        "steps": result.steps, "duration": result.duration, "windows": result.windows,
        "window_time": result.window_time,
        "parameters": {e.name: {"value": number(e.value), "half_width_95": number(e.half_width),
                                "profile": e.profile_value, "identified": e.identified, "reason": e.reason}
                       for e in result.estimates},
        "electrical_residual_rms": number(result.electrical.residual_rms) if result.electrical else None,
        "electrical_allowed_rms": number(result.electrical_allowed_rms),
        "mechanical_residual_rms": number(result.mechanical.residual_rms),
        "mechanical_allowed_rms": number(result.mechanical_allowed_rms),
        "loads": [{"start": d.start, "end": d.end, "torque": d.torque, "half_width_95": d.half_width}
                  for d in result.loads],
        "largest_acceleration": result.largest_acceleration,
        "largest_current_rate": result.largest_current_rate,
    }


# ---------------------------------------------------------------------------
# --write


def motor_comment(result: Identification, log: str, names: list[str]) -> list[str]:
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = (f"{COMMENT_MARKER[2:]} on {when}: {', '.join(names)} by least squares over {result.duration:.3g} s "
            f"of {Path(log).name} (95 % intervals: "
            + ", ".join(f"{e.name} +-{100 * e.half_width / e.value:.2g} %" for e in result.estimates
                        if e.name in names) + ").")
    return ["# " + line for line in textwrap.wrap(text, COMMENT_WIDTH - 2)]


def write_motor(path: str | Path, result: Identification, log: str) -> list[str]:
    """Write the identified parameters into the profile's motor: section; returns their names."""
    values = result.identified()
    names = [n for n in PARAMETERS if n in values]
    if not names:
        return []
    comment = motor_comment(result, log, names)
    written = {n: f"{values[n] * SCALE.get(n, 1.0):.5g} {WRITE_UNITS[n]}" for n in names}

    def edit(text: str) -> str:
        for i, name in enumerate(names):
            text = rewrite_value(text, "motor", name, written[name], comment if i == 0 else [], (COMMENT_MARKER,))
        return text

    def expected(old: DriveProfile) -> DriveProfile:  # the values as the loader reads what was written
        read = {n: parse_quantity(written[n], QUANTITY[n]) for n in names}
        return replace(old, motor=replace(old.motor, **read))

    write_checked(path, edit, expected, "the motor's parameters")
    return names


# ---------------------------------------------------------------------------
# --plot


def plot(path: str, steps: Steps, result: Identification, profile: DriveProfile) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    current, speed = predict(steps, result, profile.step)
    t = steps.time - steps.time[0]
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for ax, measured, model, label, unit in ((axes[0], steps.current, current, "current", "A"),
                                             (axes[2], steps.speed, speed, "speed", "rad/s")):
        ax.plot(t, measured, lw=0.6, label=f"measured {label}")
        ax.plot(t, model, lw=0.6, label=f"model-predicted {label}")
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].plot(t, steps.current - current, lw=0.5, color="tab:red")
    axes[1].set_ylabel("current residual (A)")
    axes[3].plot(t, steps.speed - speed, lw=0.5, color="tab:red")
    axes[3].set_ylabel("speed residual (rad/s)")
    axes[3].set_xlabel("s from the first step")
    axes[0].set_title(f"{profile.name}: the identified model driven by the measured voltage (current) and the "
                      "measured current (speed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------


def _do_identify(args: argparse.Namespace) -> int:
    profile = with_node(load_profile(args.profile), args.node)
    if profile.frames is None:
        raise UsageError(f"{args.profile}: the profile has no frames: layout to read the log with")
    if not Path(args.log).is_file():
        raise UsageError(f"{args.log}: no such file")
    check_log_path(args.log, "log", READ_SUFFIXES)
    try:
        steps = read_steps(args.log, profile)
    except (OSError, can.CanError) as err:
        raise DataError(f"{args.log}: {err}") from None
    except ValueError as err:  # python-can's readers raise it for a damaged file
        if isinstance(err, DataError):
            raise
        raise DataError(f"{args.log}: {err}") from None
    result = identify(steps, profile, resolution(profile))
    print("\n".join(result_lines(result, profile)))
    if args.report:
        Path(args.report).write_text(json.dumps(report_json(result, profile), indent=1) + "\n", encoding="utf-8")
    if args.write:
        written = write_motor(args.profile, result, args.log)
        if written:
            print(f"wrote {', '.join(written)} into {args.profile}")
        else:
            print(f"wrote nothing into {args.profile}: no parameter identified")
    if args.plot:
        try:
            plot(args.plot, steps, result, profile)
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install 'dcdiag-daemon[plot]'") from None
    return EXIT_OK
