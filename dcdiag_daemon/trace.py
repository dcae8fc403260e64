"""``replay --trace STEPS.csv``: one row per step and drive, as the detectors saw it.

The columns: time, drive, the step's readings (I, omega, phi, omega*, U),
det A~ and the eq. 19 value where eq. 19 was evaluated, eq. 19's verdict
("pass", "fail", or why it was not evaluated), the faults active after the
step, then each detector's statistic (a column named by its fault kind)
and each estimate a detector keeps (``kind.name``).  The detector columns
come from the detectors themselves (``Detector.threshold``,
``Detector.estimates``): a new detector shows up without a change here.
An empty cell is a value that does not exist (nan); a stall's eq. 19 value
is ``-inf``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from typing import TextIO

from .core.model import det_state_matrix
from .pipeline import Drive

STEP_COLUMNS = ("time", "drive", "current", "speed", "position", "planned_speed", "voltage", "det_a", "eq19",
                "verdict", "faults")


def detector_labels(drive: Drive) -> list[str]:
    """A column name per detector of ``drive``: its fault kind, numbered where two share one."""
    labels: list[str] = []
    for detector in drive.diagnosis.detectors:
        label = detector.kind.label
        n = 2
        while label in labels:
            label, n = f"{detector.kind.label}#{n}", n + 1
        labels.append(label)
    return labels


def cell(value: float) -> str:
    if math.isnan(value):
        return ""
    return repr(value) if math.isfinite(value) else ("-inf" if value < 0 else "inf")


class StepTrace:
    """Writes a row whenever a drive's diagnosis has taken a new step; call ``observe`` after each frame.

    With ``keep``, also keeps each drive's series (time, eq. 19, each statistic, active faults) for a plot.
    """

    def __init__(self, stream: TextIO | None, drives: Sequence[Drive], keep: bool = False):
        self.drives = list(drives)
        self.labels = [detector_labels(d) for d in self.drives]
        # per drive, (label, detector) of each detector that keeps estimates
        self._estimators = [[(label, det) for label, det in zip(labels, d.diagnosis.detectors) if det.estimates()]
                            for labels, d in zip(self.labels, self.drives)]
        statistic_columns = list(dict.fromkeys(label for labels in self.labels for label in labels))
        estimate_columns = list(dict.fromkeys(f"{label}.{name}" for estimators in self._estimators
                                              for label, det in estimators for name in det.estimates()))
        self.columns = list(STEP_COLUMNS) + statistic_columns + estimate_columns
        self._index = {name: i for i, name in enumerate(self.columns)}
        self._writer = csv.writer(stream, lineterminator="\n") if stream is not None else None
        if self._writer is not None:
            self._writer.writerow(self.columns)
        self._last = [None] * len(self.drives)
        self.rows = 0
        self.series: list[dict[str, list]] | None = [
            {"time": [], "eq19": [], "faults": [], **{label: [] for label in labels}} for labels in self.labels
        ] if keep else None

    def observe(self) -> None:
        for index, drive in enumerate(self.drives):
            sample = drive.diagnosis.last_sample
            if sample is not None and sample is not self._last[index]:
                self._last[index] = sample
                self._step(index, drive, sample)

    def _step(self, index: int, drive: Drive, sample) -> None:
        d, p = drive.diagnosis, drive.profile
        eq19 = d.last_judgements[0]
        judged = eq19.passed is not None
        verdict = ("pass" if eq19.passed else "fail") if judged else eq19.reason
        det_a = det_state_matrix(p.motor, p.step, sample.speed, sample.planned_speed) \
            if judged and math.isfinite(eq19.value) else math.nan
        faults = "+".join(k.label for k in d.active)
        self.rows += 1
        if self._writer is not None:
            row = [""] * len(self.columns)
            row[:len(STEP_COLUMNS)] = [repr(sample.time), p.name, cell(sample.current), cell(sample.speed),
                                       cell(sample.position), cell(sample.planned_speed), cell(sample.voltage),
                                       cell(det_a), cell(eq19.value), verdict, faults]
            for label, judgement in zip(self.labels[index], d.last_judgements):
                row[self._index[label]] = cell(judgement.value)
            for label, detector in self._estimators[index]:
                for name, value in detector.estimates().items():
                    row[self._index[f"{label}.{name}"]] = cell(value)
            self._writer.writerow(row)
        if self.series is not None:
            series = self.series[index]
            series["time"].append(sample.time)
            series["eq19"].append(eq19.value)
            series["faults"].append(faults)
            for label, judgement in zip(self.labels[index], d.last_judgements):
                series[label].append(judgement.value)
