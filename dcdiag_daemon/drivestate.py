"""A read-only view of one drive's state: what status, the live view and reports read.

They read this, never the pipeline's working objects (a detector's
debouncer, the assembler's counters), so that nothing outside the
pipeline can change what it judges, and the pipeline's insides can change
without them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .core.decision import FaultKind, Judgement
from .core.profile import DriveProfile
from .core.sample import Sample
from .pipeline import Drive


@dataclass(frozen=True)
class DriveView:
    index: int  # the drive's place in the pipeline, in the profiles' order
    profile: DriveProfile
    last_sample: Sample | None
    judgement: Judgement  # eq. 19's word on the last step
    statistics: dict[str, float]  # each detector's statistic of the last step, by fault kind
    window_minimum: float  # the least eq. 19 value of the decision window, nan before the first
    active: tuple[FaultKind, ...]
    silent: bool
    steps_judged: int
    not_evaluated: dict[str, int]
    malformed: dict[str, int]
    incomplete_steps: int
    minimum: float  # the least eq. 19 value since the start (inf before the first), and when (nan before)
    minimum_time: float
    estimates: dict[str, float] = field(default_factory=dict)  # what the detectors estimate of it, KIND/NAME
    carried_over: tuple[FaultKind, ...] = ()  # active before a restart or reload, not judged since
    freeze_file: str | None = None  # the freeze-frame file of its latest raise, where one is kept
    causes: dict[str, str] = field(default_factory=dict)  # the cause each active fault's raise named, by kind
    lost_steps: int = 0  # steps whose SYNC never came, as its counter or the profile's tolerance tells

    @property
    def cause(self) -> str:
        """The causes its active faults' raises named, in the order of ``active``; "" where none named one."""
        return "; ".join(self.causes[k.label] for k in dict.fromkeys((*self.active, *self.carried_over))
                         if k.label in self.causes)

    @property
    def name(self) -> str:
        return self.profile.name

    @property
    def node_id(self) -> int:
        return self.profile.node_id

    @property
    def state(self) -> str:
        """ok, fault, carried over, no data, waiting, at rest, or why the last step was not judged."""
        if self.carried_over:
            return "carried over"
        if self.silent:
            return "no data"
        if self.last_sample is None:
            return "waiting"
        if self.active:
            return "fault"
        if self.judgement.passed is None:
            return "at rest" if self.judgement.reason == "standstill" else self.judgement.reason
        return "ok"


def view_of(drive: Drive, index: int, freeze_file: str | None = None,
            causes: dict[str, str] | None = None) -> DriveView:
    d = drive.diagnosis
    return DriveView(
        index=index, profile=drive.profile, last_sample=d.last_sample, judgement=d.last_judgements[0],
        statistics={det.kind.label: j.value for det, j in zip(d.detectors, d.last_judgements)},
        window_minimum=d.window_minimum, active=tuple(d.active), silent=d.silent, steps_judged=d.steps_judged,
        not_evaluated=dict(d.not_evaluated), malformed=dict(drive.malformed),
        incomplete_steps=drive.assembler.incomplete, minimum=d.minimum,
        minimum_time=d.minimum_time, carried_over=tuple(d.carried_over), freeze_file=freeze_file,
        causes=dict(causes or {}), lost_steps=drive.assembler.lost,
        estimates={f"{det.kind.label}/{name}": v for det in d.detectors for name, v in det.estimates().items()},
    )
