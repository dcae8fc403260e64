"""The diagnosis of one drive: its state estimator, its detectors, their debouncers, and silence.

``observe`` takes each complete step; ``check_silence`` is called with the
current time (the wall clock live, the log's clock in replay) and raises
"no data" when no complete step has come for longer than the timeout.  A
drive not heard from since the start gets a longer grace: drive controllers
start after the gateway, and a burst of alarms at power-on is no news.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from .decision import Debouncer, FaultKind, Judgement, Transition
from .detectors import Detector, default_detectors
from .estimator import Resolution, StateEstimator
from .isolation import Isolation
from .parameters import ElectricalEstimate, MechanicalEstimate
from .profile import DriveProfile
from .sample import Sample

DEFAULT_TIMEOUT = 0.05  # s, for profiles without a frame layout (simulation)
DEFAULT_STARTUP_GRACE = 5.0  # s a drive never heard from gets before "no data"


@dataclass(frozen=True)
class FaultEvent:
    """A fault raised or cleared at ``time``; ``value`` is the metric that decided it."""

    time: float
    kind: FaultKind
    transition: Transition
    value: float
    cause: str = ""
    """What moved, where the detector can say: 'R +23 % +- 4 % (2 sigma; 0.9 -> 1.11 ohm)'."""


class DriveDiagnosis:
    def __init__(self, profile: DriveProfile, start_time: float, detectors: list[Detector] | None = None,
                 startup_grace: float = DEFAULT_STARTUP_GRACE, resolution: Resolution | None = None):
        self.profile = profile
        q = resolution if resolution is not None else Resolution()
        self.estimator = StateEstimator(profile, q) if profile.has_voltage else None
        self.electrical = ElectricalEstimate(profile, q.current, q.speed) if profile.has_voltage else None
        # the mechanical equation needs no voltage, but kM = kE (for J and the load) comes from the electrical
        self.mechanical = MechanicalEstimate(profile, q.current, q.speed) if profile.has_voltage else None
        self.isolation = (Isolation(profile, self.electrical, self.mechanical, self.estimator)
                          if self.electrical is not None and self.mechanical is not None else None)
        self.detectors = detectors if detectors is not None else default_detectors(profile, self.estimator,
                                                                                   self.isolation)
        # the isolation runs before the first cause kind judges, and reads the measuring-system check's decision
        kinds = [d.kind for d in self.detectors]
        self._first_cause = next((i for i, k in enumerate(kinds) if k >= FaultKind.RESISTANCE), len(kinds))
        self._symptom = kinds.index(FaultKind.MEASURING_SYSTEM) if FaultKind.MEASURING_SYSTEM in kinds else -1
        self.debouncers = [Debouncer(profile.decision) for _ in self.detectors]
        self.timeout = profile.frames.timeout if profile.frames else DEFAULT_TIMEOUT
        self.startup_grace = max(startup_grace, self.timeout)
        self.last_sample: Sample | None = None
        self.last_judgements: list[Judgement] = [Judgement(None, math.nan)] * len(self.detectors)
        self.last_seen = start_time
        self.silent = False
        self.steps_judged = 0
        self.not_evaluated: Counter[str] = Counter()
        self.minimum = math.inf  # the least eq. 19 value judged so far, and when
        self.minimum_time = math.nan
        # faults active before a restart or a reload, active again without a raise, not judged since
        self.carried_over: set[FaultKind] = set()

    @property
    def active(self) -> list[FaultKind]:
        """Faults active now, detectors' first, then no data."""
        kinds = [d.kind for d, b in zip(self.detectors, self.debouncers) if b.active]
        return kinds + [FaultKind.NO_DATA] if self.silent else kinds

    @property
    def window_minimum(self) -> float:
        """eq. 19's min over the decision window (the paper's), nan before the first judged step."""
        return self.debouncers[0].window_minimum

    def resume(self, now: float) -> None:
        """The bus is up (opened, or back after it was down) at ``now``: silence counts from here."""
        self.last_seen = max(self.last_seen, now)

    def carry_over(self, kind: FaultKind) -> bool:
        """A fault active before a restart or reload: active again, without a raise, until judged again.

        The drive's next judgement of that kind then clears it (after
        ``clear_count`` good steps, as any fault) or confirms it.  False where
        no detector of this drive raises that kind.
        """
        if kind == FaultKind.NO_DATA:
            self.silent = True
        else:
            debouncers = [b for d, b in zip(self.detectors, self.debouncers) if d.kind == kind]
            if not debouncers:
                return False
            for debouncer in debouncers:
                debouncer.active = True
        self.carried_over.add(kind)
        return True

    def observe(self, sample: Sample) -> list[FaultEvent]:
        events = []
        self.last_seen = sample.time
        if self.silent:
            self.silent = False
            self.carried_over.discard(FaultKind.NO_DATA)
            events.append(FaultEvent(sample.time, FaultKind.NO_DATA, Transition.CLEAR, math.nan))
        estimator, electrical, mechanical, isolation = self.estimator, self.electrical, self.mechanical, self.isolation
        if not sample.continuous:
            if estimator is not None:
                estimator.reset()
            for detector, debouncer in zip(self.detectors, self.debouncers):
                detector.reset()
                debouncer.reset()
        if estimator is not None:
            estimator.update(sample)  # before the detectors, which read its estimate
        if electrical is not None:
            electrical.update(sample)  # a gap restarts its window: Window.push reads sample.continuous
        if mechanical is not None:
            mechanical.update(sample)
        self.last_sample = sample
        judgements, debouncers = self.last_judgements, self.debouncers
        first_cause = self._first_cause
        carried_over = len(self.carried_over) > 0  # asked once: compiled, a set's truth is a generic call
        for i, detector in enumerate(self.detectors):
            if i == first_cause and isolation is not None:
                isolation.update(sample, self._symptom >= 0 and debouncers[self._symptom].active)
            judgement = judgements[i] = detector.judge(sample)
            if carried_over and judgement.passed is not None:
                self.carried_over.discard(detector.kind)  # judged again: cleared in time, or confirmed now
            transition = debouncers[i].update(judgement)
            if transition is not None:  # a raise comes on a failing step: its value decided it
                cause = detector.cause() if transition is Transition.RAISE else ""
                events.append(FaultEvent(sample.time, detector.kind, transition, judgement.value, cause))
        eq19 = judgements[0]
        if eq19.passed is None:
            self.not_evaluated[eq19.reason] += 1
        else:
            self.steps_judged += 1
            if eq19.value < self.minimum:
                self.minimum, self.minimum_time = eq19.value, sample.time
        return events

    def check_silence(self, now: float) -> FaultEvent | None:
        """'No data' once the drive's steps stopped for longer than its limit, as the bus is known quiet
        up to ``now``; raised at the moment the limit ran out (its last step's time on the step clock
        plus the limit), not when it was checked, so that the checks' cadence and the frames' delivery
        do not move it; its value is the silence seen at the check."""
        limit = self.timeout if self.last_sample is not None else self.startup_grace
        if not self.silent and now - self.last_seen > limit:
            self.silent = True
            return FaultEvent(self.last_seen + limit, FaultKind.NO_DATA, Transition.RAISE, now - self.last_seen)
        return None
