"""The trend records: each drive's drift in trends.jsonl, beside the fault history, at the daemon's trend
interval; no fault.

The daemon runs on a scripted, quiet bus and a scripted clock; the drives'
estimates are made by hand (the online fits would need minutes of frames
to settle), so the drift each record must carry is known before the run:
an estimate of R 3.1 % above the profile's is a drift of +0.031.
"""

import json
import subprocess
import sys
from dataclasses import replace
from datetime import datetime, timezone

import pytest

from dcdiag_daemon import cli
from dcdiag_daemon.daemon import Daemon, DaemonOptions
from dcdiag_daemon.engine import HistoryWriter, TrendWriter
from dcdiag_daemon.errors import UsageError
from dcdiag_daemon.history import TRENDS_FILENAME, FaultHistory
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES
from .test_daemon import Clock, ScriptedBus

NAN = float("nan")
POLLS = 225  # quiet polls of 0.02 s each (daemon.POLL): 4.5 s, short of the 5 s a never-heard drive has
# x-axis: R 0.9 ohm, kE 0.3 V*s/rad, J 1.5e-3 kg*m^2; y-axis: R 0.45 ohm (drives/*.yaml)
X_ESTIMATES = {"resistance/R": 0.9279, "flux/kE": 0.2988, "inertia/J": 1.518e-3, "friction/kfr": 0.9e-3}
X_DRIFT = {"R": 0.031, "kE": -0.004, "J": 0.012}  # 0.9279 / 0.9 - 1, 0.2988 / 0.3 - 1, 1.518 / 1.5 - 1
Y_ESTIMATES = {"resistance/R": 0.441, "flux/kE": NAN, "inertia/J": NAN}
Y_DRIFT = {"R": -0.02}  # 0.441 / 0.45 - 1; kE and J not known yet


class StallingBus(ScriptedBus):
    """A quiet bus whose script's STALL is a wait of 2.5 s: the daemon off the CPU (a loaded machine)."""

    def recv(self, timeout=None):
        if self.script and self.script[0] is STALL:
            self.script.pop(0)
            self.clock.t += 2.5
            return None
        return super().recv(timeout)


STALL = object()


def run_daemon(tmp_path, interval, script=(None,) * POLLS):
    """4.5 s of the daemon from t = 1000 s with the trend every ``interval`` s; the trend records it wrote
    (trends.jsonl).

    The hand-made status: the x-axis judged until 1002.5 s, its fits settled from the start; the y-axis's
    fits without a level until 1002.5 s, then R alone, judged all along.
    """
    clock = Clock()
    ref = [None]
    history, trends = FaultHistory(tmp_path), FaultHistory(tmp_path, filename=TRENDS_FILENAME)
    pipeline = Pipeline(load_profiles([DRIVES / "x-axis.yaml", DRIVES / "y-axis.yaml"]), clock())
    daemon = Daemon(lambda ids: StallingBus(script, clock, ref), pipeline, "test", None,
                    DaemonOptions(node_id=0x7E, backoff=(0.0,), trend_interval=interval),
                    clock=clock, wall=clock, observers=[HistoryWriter(history), TrendWriter(trends)])
    ref[0] = daemon
    as_the_pipeline_has_them = daemon.engine.drives

    def hand_made():
        x, y = as_the_pipeline_has_them()
        settled = clock.t >= 1002.5
        return (replace(x, estimates=X_ESTIMATES, steps_judged=int(1000 * (min(clock.t, 1002.5) - 1000))),
                replace(y, estimates=Y_ESTIMATES if settled else dict.fromkeys(Y_ESTIMATES, NAN),
                        steps_judged=int(1000 * (clock.t - 1000))))

    daemon.engine.drives = hand_made
    daemon.run()
    history.close()
    trends.close()
    return FaultHistory(tmp_path, filename=TRENDS_FILENAME).recent(100)


def seconds_after_start(record) -> float:
    when = datetime.fromisoformat(record.timestamp.replace("Z", "+00:00"))
    return when.timestamp() - 1000.0


def test_trend_records_come_at_the_interval_with_the_drift_of_the_drives_whose_fits_know_it(tmp_path):
    trends = run_daemon(tmp_path, 1.0)
    # at 1, 2, 3 and 4 s (each at the first poll of 20 ms at or after it): the x-axis while it was judged
    # (at 3 s: it was judged after the trend of 2 s, up to 2.5 s; at 4 s not since), the y-axis once its fit
    # knew R
    assert [(r.drive, round(seconds_after_start(r))) for r in trends] == [
        ("x-axis", 1), ("x-axis", 2), ("x-axis", 3), ("y-axis", 3), ("y-axis", 4)]
    for r in trends:
        assert 0 <= seconds_after_start(r) - round(seconds_after_start(r)) < 0.021
        assert (r.fault, r.metric, r.cause, r.freeze) == ("trend", None, None, None)
    x, y = trends[0], trends[3]
    assert x.node_id == 1 and x.drift == pytest.approx(X_DRIFT, abs=1e-12)
    assert x.message == "TREND x-axis (node 1): R +3.1 %, kE -0.4 %, J +1.2 %"
    assert y.node_id == 2 and y.drift == pytest.approx(Y_DRIFT, abs=1e-12)
    assert y.message == "TREND y-axis (node 2): R -2.0 %"
    # a trend is no fault: the history of the faults gets no line (none was raised in these 4.5 s)
    assert [p.name for p in tmp_path.iterdir()] == ["trends.jsonl"]


def test_a_late_pass_makes_one_trend_late_and_the_next_comes_on_time(tmp_path):
    # quiet polls to 1.2 s, 2.5 s off the CPU (to 3.7 s), polls again to 4.5 s: the trends of 2 and 3 s fall
    # due together and are one, at 3.7 s; that of 4 s comes at 4 s, not 1 s after the late one
    trends = run_daemon(tmp_path, 1.0, (None,) * 60 + (STALL,) + (None,) * 40)
    assert [(r.drive, round(seconds_after_start(r), 1)) for r in trends] == [
        ("x-axis", 1.0), ("x-axis", 3.7), ("y-axis", 3.7), ("y-axis", 4.0)]


def test_an_interval_of_0_writes_no_trend(tmp_path):
    assert run_daemon(tmp_path, 0.0) == []


def test_the_trend_interval_flag_in_seconds_an_hour_by_default_0_off():
    parse = cli.build_parser().parse_args
    assert parse([]).trend_interval == 3600.0
    assert parse(["--trend-interval", "0"]).trend_interval == 0.0
    assert parse(["--trend-interval", "600"]).trend_interval == 600.0
    with pytest.raises(UsageError, match="--trend-interval"):
        parse(["--trend-interval", "-1"])


def test_the_daemon_writes_its_trends_into_trends_jsonl_and_its_faults_into_history_jsonl(tmp_path):
    # the demo (README): the y-axis jams at 4.05 s and raises; a trend each second once the fits have a level
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "--demo", "--no-tui", "--duration", "8",
                          "--state-dir", str(tmp_path), "--trend-interval", "1"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr

    def lines(name):
        return [json.loads(line) for line in (tmp_path / name).read_text("utf-8").splitlines()]

    faults, trends = lines("history.jsonl"), lines("trends.jsonl")
    assert {f["action"] for f in faults} <= {"raise", "clear"} and ("y-axis", "raise") in {
        (f["drive"], f["action"]) for f in faults}
    assert trends and {(t["action"], t["fault"]) for t in trends} == {("trend", "trend")}
    assert {t["drive"] for t in trends} <= {"x-axis", "y-axis", "z-axis"}
