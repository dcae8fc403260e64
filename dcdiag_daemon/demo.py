"""The demo: a simulated three-axis machine on python-can's virtual bus.

Each axis plays its profile's work cycle; the second axis meets a jam it
cannot overcome in the middle of its second cycle, for one second, and its
loop of three cycles repeats.  The frames are simulated once, before the
machine starts, and then played in real time, so the demo needs no more CPU
than the daemon it shows.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import can

from .codec import SYNC_ID
from .core.faults import Fault
from .core.profile import DriveProfile
from .core.simulator import DriveSimulator
from .core.trajectory import preset
from .simulation import FrameEncoder, SimulatedDrive, common_step

CHANNEL = "dcdiag-demo"
FAULTY_AXIS = 1  # the second profile
FAULT_CYCLES = 3  # the faulty axis loops over three cycles, the fault in the second
JAM_TORQUE_SHARE = 1.5  # of the stall torque kM * I_max: more than the motor can give
SUBSTEPS = 5  # the drives' controllers at five times the telemetry rate keep the demo's start short


class DemoMachine:
    def __init__(self, profiles: Sequence[DriveProfile], seed: int = 1):
        self.profiles = list(profiles)
        self.step = common_step([SimulatedDrive(p) for p in self.profiles])
        self.seed = seed
        self.loops: list[list[list[tuple[int, bytes, bool]]]] = []
        self.fault: tuple[str, Fault] | None = None
        self.started = threading.Event()
        self.t0 = 0.0

    def _jam(self, profile: DriveProfile, cycle: float) -> Fault:
        """A collision at the middle of the second cycle's first cruise, lasting one second."""
        torque = JAM_TORQUE_SHARE * profile.motor.kM * profile.limits.current
        start = round(cycle + 0.35 * cycle, 3)
        return Fault("jam", round(torque, 2), start, start + 1.0)

    def prepare(self) -> None:
        """Simulate each axis's loop once (a few seconds of CPU)."""
        for index, profile in enumerate(self.profiles):
            cycle = preset(profile.trajectory, profile)
            cycles, faults = 1, ()
            if index == FAULTY_AXIS % len(self.profiles):
                cycles = FAULT_CYCLES
                jam = self._jam(profile, cycle.duration)
                faults = (jam,)
                self.fault = (profile.name, jam)
            steps = int(round(cycles * cycle.duration / self.step))
            telemetry = DriveSimulator(profile, cycle.repeat(cycles), faults=faults, seed=self.seed + index,
                                       substeps=SUBSTEPS).run(steps)
            self.loops.append(FrameEncoder(profile).encode_run(telemetry))

    def play(self, bus: can.BusABC, stop: threading.Event) -> None:
        """Send step after step in real time until ``stop``; a late step is sent at once, never skipped.

        ``bus`` should keep the frames' timestamps (virtual: preserve_timestamps=True).
        """
        sync = any(p.frames.sync for p in self.profiles)
        self.t0 = time.time()
        self.started.set()
        k = 0
        while not stop.is_set():
            t = self.t0 + k * self.step  # stamped with its schedule, as a drive's own clock would
            delay = t - time.time()
            if delay > 0 and stop.wait(delay):
                break
            if sync:
                bus.send(can.Message(timestamp=t, arbitration_id=SYNC_ID, data=b"", is_extended_id=False))
            for loop in self.loops:
                for can_id, data, extended in loop[k % len(loop)]:
                    bus.send(can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=extended))
            k += 1

    def fault_times(self) -> list[tuple[float, float]]:
        """(start, end) wall-clock times of the jams played so far."""
        if self.fault is None or not self.started.is_set():
            return []
        name, jam = self.fault
        period = len(self.loops[FAULTY_AXIS % len(self.loops)]) * self.step
        elapsed = time.time() - self.t0
        times = []
        n = 0
        while n * period + jam.start <= elapsed:
            times.append((self.t0 + n * period + jam.start, self.t0 + n * period + jam.end))
            n += 1
        return times
