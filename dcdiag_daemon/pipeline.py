"""From frames to fault events: decode, assemble steps, judge, decide.

Transport-free: it is handed ``(can_id, data, timestamp)`` and flags, never a
``can.Message`` or a bus, so the live daemon, replay and the benchmarks run
the very same path.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

from .codec import SYNC_ID, FrameDecoder, MalformedFrame, Payload, Route, route_key
from .core.assembly import Part, StepAssembler
from .core.decision import FaultKind
from .core.diagnosis import DEFAULT_STARTUP_GRACE, DriveDiagnosis, FaultEvent
from .core.estimator import Resolution
from .core.profile import DriveProfile
from .core.sample import Sample
from .freeze.capture import FreezeCapture

SYNC_KEY: Final = route_key(SYNC_ID, False)
RESOLVED: Final = ("current", "speed", "position", "voltage")  # the roles whose rounding the state estimator knows


@dataclass
class Drive:
    """One drive's state in the pipeline."""

    profile: DriveProfile
    assembler: StepAssembler
    diagnosis: DriveDiagnosis
    malformed: Counter = field(default_factory=Counter)
    samples: list[Sample] | None = None
    """Every step assembled, kept when set to a list (``identify`` reads a whole log's steps); None live."""


@dataclass
class FrameCounts:
    """Frames seen by kind: what the status line and the live view show."""

    received: int = 0
    unknown: int = 0
    remote: int = 0
    error_frames: int = 0
    malformed: int = 0


class Pipeline:
    def __init__(self, profiles: Sequence[DriveProfile], start_time: float,
                 startup_grace: float = DEFAULT_STARTUP_GRACE, previous: "Pipeline | None" = None):
        """``previous``: the pipeline these profiles replace (a reload).

        A drive whose profile is unchanged keeps its state (its window, its
        faults); one changed keeps its active faults, carried over; the
        frame counts carry on.  The drives of ``previous``
        that are no more (by name and node id) go to ``to_clear`` with their active faults, and of
        those changed the faults they no longer judge: those are to be cleared.
        """
        self.decoder = FrameDecoder(profiles)  # refuses a profile without a frame layout
        old = {(d.profile.name, d.profile.node_id): d for d in previous.drives} if previous is not None else {}
        self.drives: list[Drive] = []
        self.to_clear: list[tuple[Drive, FaultKind]] = []  # (a drive of previous, a fault of it)
        for p, resolution in zip(profiles, self.decoder.resolutions):
            before = old.pop((p.name, p.node_id), None)
            if before is not None and before.profile == p:
                self.drives.append(before)
                continue
            drive = self._drive(p, start_time, startup_grace, resolution)
            if before is not None:
                self.to_clear += [(before, kind) for kind in before.diagnosis.active
                                  if not drive.diagnosis.carry_over(kind)]
            self.drives.append(drive)
        self.to_clear += [(d, kind) for d in old.values() for kind in d.diagnosis.active]
        self.counts: FrameCounts = previous.counts if previous is not None else FrameCounts()
        # per frame id, its route and, per drive it feeds (in the drives' order), that drive's part of the frame
        self._routes = {key: (route, self._deliveries(route)) for key, route in self.decoder.routes.items()}
        self._sync_assemblers = [self.drives[i].assembler for i in self.decoder.sync_drives]
        # freeze frames (freeze/capture.py): every frame of a drive kept before it is judged, so that the
        # frame that raises a fault is among those before the raise; None keeps none
        self.capture: FreezeCapture | None = None

    @staticmethod
    def _drive(profile: DriveProfile, start_time: float, startup_grace: float,
               resolution: dict[str, float]) -> Drive:
        layout = profile.frames
        assert layout is not None  # FrameDecoder refused it
        return Drive(profile, StepAssembler(layout.roles(), profile.step, layout.sync, layout.tolerance,
                                            layout.sync_counter, layout.timeout),
                     DriveDiagnosis(profile, start_time, startup_grace=startup_grace,
                                    resolution=Resolution(*(resolution.get(role, 0.0) for role in RESOLVED))))

    def _deliveries(self, route: Route) -> list[tuple[Drive, Part, int]]:
        """(drive, its part of the frame, its index) per drive of ``route``."""
        indices: dict[int, list[int]] = {}
        for index, target in enumerate(route.targets):
            indices.setdefault(target.drive, []).append(index)
        out = []
        for d, mine in indices.items():
            drive = self.drives[d]
            out.append((drive, drive.assembler.part([route.targets[i].role for i in mine], mine), d))
        return out

    def on_frame(self, can_id: int, data: Payload, timestamp: float, is_extended: bool = False,
                 is_remote: bool = False) -> list[tuple[Drive, FaultEvent]]:
        """One received data or remote frame; error frames go to ``on_error_frame``."""
        self.counts.received += 1
        key = route_key(can_id, is_extended)
        capture = self.capture
        if capture is not None:
            capture.keep(key, can_id, data, timestamp, is_extended, is_remote)
        entry = self._routes.get(key)
        if entry is None:
            if key == SYNC_KEY and self._sync_assemblers:
                if is_remote:
                    self.counts.remote += 1
                else:
                    counter = data[0] if len(data) == 1 else 0  # CiA 301: a SYNC is empty or its counter
                    for assembler in self._sync_assemblers:
                        assembler.on_sync(timestamp, counter)
            else:
                self.counts.unknown += 1
            return []
        if is_remote:
            self.counts.remote += 1
            return []
        route, deliveries = entry
        try:
            values = self.decoder.decode(route, data)
        except MalformedFrame as err:
            self.counts.malformed += 1
            for index in {t.drive for t in route.targets}:
                self.drives[index].malformed[err.kind] += 1
            return []
        events = []
        for drive, part, index in deliveries:
            sample = drive.assembler.on_part(part, values, timestamp)
            if sample is not None:
                if drive.samples is not None:
                    drive.samples.append(sample)
                for event in drive.diagnosis.observe(sample):
                    events.append((drive, event))
                if capture is not None:  # after the step is judged: a checkpoint of the drive's state is due now and then
                    capture.stepped(index, drive, sample.time)
        return events

    def on_error_frame(self) -> None:
        self.counts.received += 1
        self.counts.error_frames += 1

    def check_silence(self, now: float) -> list[tuple[Drive, FaultEvent]]:
        """'No data' for every drive whose steps stopped coming."""
        events = []
        for drive in self.drives:
            event = drive.diagnosis.check_silence(now)
            if event is not None:
                events.append((drive, event))
        return events

    def resume(self, now: float) -> None:
        """The bus is up at ``now``: no drive is silent for the time it was not."""
        for drive in self.drives:
            drive.diagnosis.resume(now)

    def interrupt(self) -> None:
        """The bus was down: no step may be assembled or judged across the gap."""
        for drive in self.drives:
            drive.assembler.reset()
