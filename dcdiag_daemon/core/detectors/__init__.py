"""Detectors: each judges a step against one model of a healthy drive.

A detector is a subclass of ``Detector`` with a ``kind`` (the ``FaultKind``
it raises), ``judge(sample) -> Judgement`` and ``reset()`` (forget history
after a gap); what it shows beyond that (``threshold()``, ``estimates()``)
is what ``replay --trace`` and ``--plot`` draw for every detector, new ones
included.  A base class, not a protocol: compiled (setup.py), a call
through a base class is a C call, through a protocol a Python one.
Adding a detector is adding a module here and naming it in ``default_detectors``.
"""

from __future__ import annotations

import math
from typing import ClassVar

from ..decision import FaultKind, Judgement
from ..estimator import StateEstimator
from ..isolation import Isolation
from ..profile import DriveProfile
from ..sample import Sample


class Detector:
    kind: ClassVar[FaultKind]

    def judge(self, sample: Sample) -> Judgement:
        raise NotImplementedError

    def reset(self) -> None:
        raise NotImplementedError

    def cause(self) -> str:
        """What moved, in words, at a raise; empty where the kind says all the detector knows."""
        return ""

    def threshold(self) -> float:
        """What its statistic (a judgement's value) is held against; nan where there is no one number."""
        return math.nan

    def estimates(self) -> dict[str, float]:
        """Named estimates it keeps of the drive (a parameter, say), nan while unknown; the same names every step."""
        return {}


def default_detectors(profile: DriveProfile, estimator: StateEstimator | None = None,
                      isolation: Isolation | None = None) -> list[Detector]:
    """The detectors every drive gets, in the order their faults are reported.

    ``estimator`` is the drive's state estimator and ``isolation`` the
    isolation over its online parameter estimates, where they run: updated
    before the detectors that read them judge each step.  The cause kinds
    (7-14) come last: the isolation reads the measuring-system check's
    decision of the same step.
    """
    from .consistency import ConsistencyDetector
    from .identifiability import IdentifiabilityDetector
    from .limits import LimitDetector
    from .parameters import CAUSE_DETECTORS
    from .residual import ResidualDetector

    detectors: list[Detector] = [IdentifiabilityDetector(profile, estimator), ConsistencyDetector(profile),
                                 LimitDetector(profile)]
    if estimator is not None:
        detectors.append(ResidualDetector(profile, estimator))
    if isolation is not None:
        detectors += [cause(isolation) for cause in CAUSE_DETECTORS]
    return detectors
