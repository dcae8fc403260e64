"""The cause a detector names at a raise reaches the history, the replay report and the status.

A simulated x-axis whose R rises 20 % (the simulator's resistance fault) is
replayed: the cause must name R and a rise near the true +20 % everywhere
it is shown, and a healthy drive's status names none.
"""

import json
import re
import subprocess
import sys

import pytest

from dcdiag_daemon.candump import read_candump
from dcdiag_daemon.commands.replay import Replay
from dcdiag_daemon.engine import HistoryWriter
from dcdiag_daemon.history import FaultHistory
from dcdiag_daemon.profiles import load_profile
from dcdiag_daemon.sparkplug.payload import drive_metrics
from dcdiag_daemon.status import Snapshot

from .conftest import DRIVES

X_AXIS = str(DRIVES / "x-axis.yaml")
# "R +19 % +- 0.4 % (2 sigma; 0.9 -> 1.07 ohm)": R, a signed relative change in percent, from and to in ohm
R_RISE = re.compile(r"\bR \+(\d+(?:\.\d+)?) %.*\(.*?([\d.]+) -> ([\d.]+) ohm\)")
PROFILE_R = 0.9  # drives/x-axis.yaml


def cli(*args):
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def assert_names_the_true_rise(cause):
    """The injected fault is R x 1.2 of the profile's 0.9 ohm: a rise of R, from about 0.9 ohm.

    The raise comes as soon as the change is significant, while the fast fit is still on its way
    to the true +20 % (tests/test_parameters.py): so a rise above +5 %, and not beyond +30 %.
    """
    assert cause, "no cause named"
    match = R_RISE.search(cause)
    assert match, cause
    rise, before, after = map(float, match.groups())
    assert 5.0 < rise <= 30.0, cause
    assert before == pytest.approx(PROFILE_R, rel=0.05) and before < after <= 1.3 * PROFILE_R, cause


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("cause") / "r.log"
    # the estimates need a few seconds of motion to settle before the change: the fault comes at 10 s
    cli("simulate", X_AXIS, "--duration", "14", "--seed", "13", "--fault", "resistance:x1.2@10s",
        "--output", str(path))
    return path


def test_the_history_record_and_the_status_name_the_cause(log, tmp_path):
    history = FaultHistory(tmp_path)
    replay = Replay([load_profile(X_AXIS)], 0x7F, observers=[HistoryWriter(history)])
    for frame in read_candump(str(log)):
        replay.feed_frame(*frame)
    replay.finish()
    history.close()
    raises = [r for r in FaultHistory(tmp_path).recent(100) if r.action == "raise" and r.fault == "resistance"]
    assert len(raises) == 1
    assert_names_the_true_rise(raises[0].cause)
    # the drift at the raise, read back from the file: R risen as the cause says, kE where it was
    assert raises[0].drift["R"] == pytest.approx(float(R_RISE.search(raises[0].cause).group(3)) / PROFILE_R - 1.0,
                                                 abs=0.02)
    assert abs(raises[0].drift["kE"]) < 0.02

    snapshot = replay.engine.snapshot(replay.last)
    [drive] = snapshot.drives
    assert "resistance" in drive.active
    assert_names_the_true_rise(drive.cause)
    # and the drive's drift against its profile (the simulated drive is the profile's, R x 1.2 from 10 s): R
    # on its way to +20 %, as the cause says; kE unmoved; J within the campaign's +-15 %; the load no motor
    # parameter (no nominal), among the estimates only
    assert 0.05 < drive.drift["R"] <= 0.3 and abs(drive.drift["kE"]) < 0.02 and abs(drive.drift["J"]) < 0.15
    assert drive.estimates["resistance/R"] == pytest.approx(PROFILE_R * (1.0 + drive.drift["R"]))
    assert set(drive.drift) == {"R", "kE", "J"} and {"friction/kfr", "load/M"} <= set(drive.estimates)
    # the status socket's JSON line and the MQTT metrics carry it
    again = Snapshot.from_dict(json.loads(json.dumps(snapshot.to_dict())))
    assert again.drives[0].cause == drive.cause and again.drives[0].drift == drive.drift
    assert drive_metrics(drive, {})["cause"].value == drive.cause


def test_the_replay_report_and_summary_name_the_cause(log, tmp_path):
    report_path = tmp_path / "r.json"
    out = cli("replay", str(log), "--profiles", X_AXIS, "--report", str(report_path))
    [drive] = json.loads(report_path.read_text())["drives"]
    [fault] = [f for f in drive["faults"] if f["kind"] == "resistance"]
    assert_names_the_true_rise(fault["cause"])
    [line] = [ln for ln in out.splitlines() if ln.strip().startswith("resistance raised")]
    assert fault["cause"] in line


def test_a_healthy_drive_has_no_cause_in_the_status(tmp_path):
    path = tmp_path / "healthy.log"
    cli("simulate", X_AXIS, "--duration", "3", "--seed", "5", "--output", str(path))
    replay = Replay([load_profile(X_AXIS)], 0x7F)
    for frame in read_candump(str(path)):
        replay.feed_frame(*frame)
    replay.finish()
    [drive] = replay.engine.snapshot(replay.last).drives
    assert drive.active == () and drive.cause == ""
