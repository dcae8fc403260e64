"""``replay --trace`` and ``--plot``: the rows against the replay report and against cantools' decoding."""

import csv
import json
import math
from types import SimpleNamespace

import can
import pytest

from dcdiag_daemon.core.decision import FaultKind, Judgement
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.trace import STEP_COLUMNS, StepTrace

from .test_replay import DB, X_AXIS, cli



@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trace")
    log, steps, report, png = (folder / n for n in ("jam.log", "steps.csv", "report.json", "trace.png"))
    cli("simulate", X_AXIS, "--duration", "3", "--seed", "5", "--fault", "jam:5Nm@1s-2s", "--output", str(log))
    cli("replay", str(log), "--profiles", X_AXIS, "--trace", str(steps), "--report", str(report), "--plot", str(png))
    with steps.open() as f:
        rows = list(csv.DictReader(f))
    return log, rows, json.loads(report.read_text()), png


def number(text):
    return math.nan if text == "" else float(text)


def test_columns(traced):
    _, rows, _, _ = traced
    assert list(rows[0]) == list(STEP_COLUMNS) + ["unidentifiable", "measuring_system", "limit_exceeded", "residual",
                                                    "resistance", "flux", "friction", "inertia", "load",
                                                    "current_sensor", "speed_sensor", "position_sensor",
                                                    # the parameter each cause kind is about, as the online
                                                    # estimates have it (nan until their fit has a level)
                                                    "resistance.R", "flux.kE", "friction.kfr", "inertia.J",
                                                    "load.M"]


def test_rows_agree_with_the_report(traced):
    _, rows, report, _ = traced
    [drive] = report["drives"]
    verdicts = {}
    for row in rows:
        verdicts[row["verdict"]] = verdicts.get(row["verdict"], 0) + 1
    assert verdicts.pop("pass", 0) + verdicts.pop("fail", 0) == drive["steps_evaluated"]
    assert verdicts == drive["steps_not_evaluated"]
    judged = [r for r in rows if r["verdict"] in ("pass", "fail")]
    least = min(judged, key=lambda r: number(r["eq19"]))
    assert least["eq19"] == "-inf" == drive["minimum_eq19"]
    assert float(least["time"]) == drive["minimum_eq19_time"]
    # each fault's name is in the faults column from the raise to the clear the report gives
    # the jam leaves the model; the torque that holds the shaft is an overload (load), still active at the end
    assert sorted(f["kind"] for f in drive["faults"]) == ["load", "residual", "unidentifiable"]
    for fault in drive["faults"]:
        active = [fault["kind"] in r["faults"].split("+") for r in rows]
        on = [float(r["time"]) for r, now, before in zip(rows[1:], active[1:], active) if now and not before]
        off = [float(r["time"]) for r, now, before in zip(rows[1:], active[1:], active) if before and not now]
        # (the report's times are those of the frame that completed the step: within its 1 ms)
        assert len(on) == 1 and len(off) == (fault["cleared"] is not None) and active[-1] == (not off)
        assert 0 <= fault["raised"] - on[0] < 1e-3 and all(0 <= fault["cleared"] - t < 1e-3 for t in off)
    assert all(r["unidentifiable"] == r["eq19"] for r in rows)


def test_readings_are_the_frames_as_cantools_decodes_them(traced):
    log, rows, _, _ = traced
    by_time = {}
    for msg in can.LogReader(str(log)):
        if msg.arbitration_id in (0x181, 0x281):
            by_time.setdefault(round(msg.timestamp, 4), {}).update(DB.decode_message(msg.arbitration_id - 1, msg.data))
    row = rows[1500]
    signals = by_time[round(float(row["time"]), 4)]
    assert float(row["current"]) == pytest.approx(signals["CurrentActual"], abs=1e-9)
    assert float(row["speed"]) == pytest.approx(signals["VelocityActual"], abs=1e-9)
    assert float(row["planned_speed"]) == pytest.approx(signals["VelocityDemand"], abs=1e-9)


def test_plot_is_a_png(traced):
    *_, png = traced
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class Estimating:
    """A detector of a kind the trace was never told of, with estimates (duck-typed: the compiled
    ``Detector`` base cannot be subclassed from interpreted code)."""

    kind = FaultKind.NO_DATA

    def threshold(self):
        return 3.0

    def estimates(self):
        return {"R": 1.5, "J": math.nan}


def test_a_new_detector_gets_its_columns(tmp_path):
    profile = load_profiles([X_AXIS])[0]
    drive = Pipeline([profile], 0.0).drives[0]
    real = drive.diagnosis
    diagnosis = SimpleNamespace(detectors=real.detectors + [Estimating()], last_sample=None, active=[],
                                last_judgements=[Judgement(None, math.nan, "standstill")] * len(real.detectors)
                                + [Judgement(True, 0.25)])
    fake = SimpleNamespace(profile=profile, diagnosis=diagnosis)
    out = tmp_path / "t.csv"
    with out.open("w") as f:
        trace = StepTrace(f, [fake])
        diagnosis.last_sample = Sample(0.5, 1.0, 0.0, 0.0, 0.0, math.nan)
        trace.observe()
        trace.observe()  # the same step: no second row
    rows = list(csv.DictReader(out.open()))
    assert "no_data" in rows[0] and list(rows[0])[-2:] == ["no_data.R", "no_data.J"]
    assert [(r["time"], r["verdict"], r["no_data"], r["no_data.R"], r["no_data.J"]) for r in rows] == \
        [("0.5", "standstill", "0.25", "1.5", "")]
