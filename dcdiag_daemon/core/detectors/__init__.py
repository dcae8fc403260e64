"""Detectors: each judges a step against one model of a healthy drive.

A detector is a class with a ``kind`` (the ``FaultKind`` it raises),
``judge(sample) -> Judgement`` and ``reset()`` (forget history after a gap).
Adding a detector is adding a module here and naming it in ``default_detectors``.
"""

from __future__ import annotations

from typing import Protocol

from ..decision import FaultKind, Judgement
from ..profile import DriveProfile
from ..sample import Sample


class Detector(Protocol):
    kind: FaultKind

    def judge(self, sample: Sample) -> Judgement: ...

    def reset(self) -> None: ...


def default_detectors(profile: DriveProfile) -> list[Detector]:
    """The detectors every drive gets, in the order their faults are reported."""
    from .consistency import ConsistencyDetector
    from .identifiability import IdentifiabilityDetector
    from .limits import LimitDetector

    return [IdentifiabilityDetector(profile), ConsistencyDetector(profile), LimitDetector(profile)]
