"""Simulated drives as frames: the core's simulator played through the profiles' layouts.

Shared by ``simulate`` (to a bus in real time, or to a log file as fast as
possible), the demo and the tests.  Each step k of every drive becomes, in
order, a SYNC frame (when the layouts use one; with the CiA 301 counter, so
that lost steps are told from late ones) and the drive's frames, all stamped
t0 + k*T.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from .codec import SYNC_ID, load_dbc, sync_data
from .core.faults import Fault
from .core.profile import DriveProfile
from .core.simulator import DriveSimulator
from .core.trajectory import preset
from .errors import ConfigurationError, ProfileError

FRAME_SPACING = 20e-6  # s between a step's frames, as they would queue on a 1 Mbit/s bus


class FrameEncoder:
    """Telemetry of one drive -> its frames, by its DBC layout (cantools encodes)."""

    def __init__(self, profile: DriveProfile):
        layout = profile.frames
        if layout is None:
            raise ProfileError(profile.source, "frames", "is required to simulate a drive's frames")
        db = load_dbc(layout.dbc)
        self.messages = []  # (can_id, message, {signal: role}, is_extended)
        by_message: dict[str, dict[str, str]] = {}
        for role, ref in layout.roles().items():
            by_message.setdefault(ref.message, {})[ref.signal] = role
        for name, signals in by_message.items():
            try:
                message = db.get_message_by_name(name)
            except KeyError:
                raise ProfileError(profile.source, "frames", f"no message {name!r} in {layout.dbc}") from None
            self.messages.append((message.frame_id + layout.id_offset, message, signals, message.is_extended_frame))
        try:  # what cantools refuses to encode (a signal it cannot scale, an enum-only one) is refused now
            self.encode(dict.fromkeys(ROLES, 0.0))
        except Exception as err:  # cantools raises several kinds
            raise ProfileError(profile.source, "frames", f"cannot encode its frames by {layout.dbc}: {err}") from None

    def encode_run(self, telemetry) -> list[list[tuple[int, bytes, bool]]]:
        """The frames of every step of a single run's ``Telemetry`` (``DriveSimulator.run``)."""
        columns = {r: (telemetry.planned_speed if r == "planned_speed" else getattr(telemetry, r)[0]).tolist()
                   for r in ROLES}
        return [self.encode({r: columns[r][k] for r in ROLES}) for k in range(len(telemetry.time))]

    def encode(self, values: dict[str, float]) -> list[tuple[int, bytes, bool]]:
        """(can_id, data, is_extended) of each frame of one step."""
        frames = []
        for can_id, message, signals, extended in self.messages:
            data = {}
            for signal in message.signals:
                role = signals.get(signal.name)
                data[signal.name] = _fit(signal, values[role]) if role else 0
            frames.append((can_id, message.encode(data, scaling=True, strict=True), extended))
        return frames


def _fit(signal, value: float) -> float:
    """The value as the signal can carry it: an angle wraps like a drive's int32 position; others clip."""
    low = signal.minimum if signal.minimum is not None else -math.inf
    high = signal.maximum if signal.maximum is not None else math.inf
    if low <= value <= high:
        return value
    if signal.unit == "rad" and math.isfinite(low) and math.isfinite(high):
        span = high - low + signal.scale
        return low + (value - low) % span
    return min(max(value, low), high)


@dataclass
class SimulatedDrive:
    profile: DriveProfile
    faults: tuple[Fault, ...] = ()
    trajectory: str | None = None  # default: the profile's


def common_step(drives: Sequence[SimulatedDrive]) -> float:
    steps = {d.profile.step for d in drives}
    if len(steps) != 1:
        names = ", ".join(f"{d.profile.name} {d.profile.step * 1e3:g} ms" for d in drives)
        raise ConfigurationError(f"simulated drives share one SYNC and so one step; got {names}: "
                                 "simulate them apart")
    return steps.pop()


ROLES = ("current", "speed", "position", "planned_speed", "voltage")
Frame = tuple[float, int, bytes, bool]  # timestamp, can_id, data, is_extended


class FrameSource:
    """The frames of simulated drives, produced a chunk of steps at a time.

    Each drive's trajectory cycle repeats for as long as frames are asked
    for; the seed gives every drive its own noise stream.
    """

    def __init__(self, drives: Sequence[SimulatedDrive], seed: int | None, t0: float = 0.0,
                 horizon: float = 3600.0):
        self.step = common_step(drives)
        self.t0 = t0
        seeds = np.random.SeedSequence(seed).spawn(len(drives)) if seed is not None else [None] * len(drives)
        self.simulators = []
        for drive, drive_seed in zip(drives, seeds):
            cycle = preset(drive.trajectory or drive.profile.trajectory, drive.profile)
            trajectory = cycle.repeat(max(1, math.ceil(horizon / cycle.duration)))
            self.simulators.append(DriveSimulator(drive.profile, trajectory, faults=drive.faults, seed=drive_seed))
        self.encoders = [FrameEncoder(d.profile) for d in drives]
        self.sync = any(d.profile.frames.sync for d in drives)
        self.steps_done = 0

    def chunk(self, n_steps: int) -> list[Frame]:
        """The frames of the next ``n_steps`` steps, in bus order."""
        per_drive = [encoder.encode_run(simulator.run(n_steps))
                     for encoder, simulator in zip(self.encoders, self.simulators)]
        out: list[Frame] = []
        for k in range(n_steps):
            t = self.t0 + (self.steps_done + k) * self.step
            n = 0
            if self.sync:
                out.append((t, SYNC_ID, sync_data(self.steps_done + k), False))
                n += 1
            for steps in per_drive:
                for can_id, data, extended in steps[k]:
                    out.append((t + n * FRAME_SPACING, can_id, data, extended))
                    n += 1
        self.steps_done += n_steps
        return out


def frames(drives: Sequence[SimulatedDrive], duration: float, seed: int | None,
           t0: float = 0.0, chunk: float = 0.5) -> Iterator[Frame]:
    """Every frame of ``duration`` seconds, in bus order."""
    source = FrameSource(drives, seed, t0, horizon=duration)
    total = int(round(duration / source.step))
    per_chunk = max(1, int(round(chunk / source.step)))
    while source.steps_done < total:
        yield from source.chunk(min(per_chunk, total - source.steps_done))
