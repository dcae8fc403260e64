"""simulate -> replay round trips through every log format python-can writes."""

import json
import re
import shutil
import subprocess
import sys

import cantools
from canopen.emcy import EmcyConsumer
import pytest

from dcdiag_daemon.core.decision import FaultKind

from .conftest import DRIVES

X_AXIS = str(DRIVES / "x-axis.yaml")
DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))


def cli(*args):
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    made = {}
    for suffix in (".log", ".asc", ".blf"):
        healthy, jammed = folder / f"healthy{suffix}", folder / f"jammed{suffix}"
        cli("simulate", X_AXIS, "--duration", "3", "--seed", "5", "--output", str(healthy))
        cli("simulate", X_AXIS, "--duration", "3", "--seed", "5", "--fault", "jam:5Nm@1s-2s", "--output", str(jammed))
        made[suffix] = healthy, jammed
    return made


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_healthy_run_replays_without_a_fault(logs, suffix, tmp_path):
    report = tmp_path / "r.json"
    out = cli("replay", str(logs[suffix][0]), "--profiles", X_AXIS, "--report", str(report))
    data = json.loads(report.read_text())
    (drive,) = data["drives"]
    assert drive["faults"] == [] and "no fault" in out
    assert data["frames"]["received"] == 3 * 3000  # SYNC, TPDO1, TPDO2 per 1 ms step
    assert drive["steps_evaluated"] + sum(drive["steps_not_evaluated"].values()) == 3000


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_jam_replays_as_the_right_fault_at_the_right_log_time(logs, suffix, tmp_path):
    report, alarms = tmp_path / "r.json", tmp_path / f"alarms{suffix}"
    cli("replay", str(logs[suffix][1]), "--profiles", X_AXIS, "--report", str(report), "--output", str(alarms))
    (drive,) = json.loads(report.read_text())["drives"]
    kinds = [f["kind"] for f in drive["faults"]]
    # a held shaft leaves the model: residual too; the torque that holds it is an overload (load)
    assert sorted(kinds) == ["load", "residual", "unidentifiable"]
    fault = drive["faults"][kinds.index("unidentifiable")]
    # jam from 1 s to 2 s of log time; raised within 50 steps, cleared after the jam ends
    assert 1.0 <= fault["raised_offset"] <= 1.05
    assert fault["cleared_offset"] > 2.0
    assert float(fault["metric"]) <= drive["gamma"]
    assert drive["minimum_eq19"] == "-inf" and 1.0 <= drive["minimum_eq19_time"] <= 2.0  # stalled inside the jam


def test_alarm_log_of_a_replay_decodes_with_cantools(logs, tmp_path):
    alarms = tmp_path / "alarms.log"
    cli("replay", str(logs[".log"][1]), "--profiles", X_AXIS, "--output", str(alarms))
    frames = [line.split()[2] for line in alarms.read_text().splitlines()]
    decoded = [DB.decode_message(int(f.split("#")[0], 16), bytes.fromhex(f.split("#")[1])) for f in frames]
    # as the daemon: the error reset of its start, then the jam raised (eq. 19, the residual) and cleared
    # (eq. 19) and the overload raised (load); a CANopen master following them (canopen's EmcyConsumer) holds
    # at the end what is still active: the overload, cleared only on evidence from excited motion, and the
    # residual, cleared only on windows of the plan's conditions it failed in (the feed, where the jam began;
    # the windows that fit while the jam held the shaft are no evidence): neither is in the log's last second
    assert (decoded[0]["DriveId"], str(decoded[0]["Fault"])) == (0, "cleared")
    assert {(d["DriveId"], str(d["Fault"])) for d in decoded[1:]} == {(1, "cleared"), (1, "residual"),
                                                                      (1, "unidentifiable"), (1, "load")}
    master = EmcyConsumer()
    for f in frames:
        master.on_emcy(int(f.split("#")[0], 16), bytes.fromhex(f.split("#")[1]), 0.0)
    assert [e.code for e in master.active] == [0xFF00 + int(FaultKind.LOAD), 0xFF00 + int(FaultKind.RESIDUAL)]


CANDUMP_LINE = re.compile(r"^\(\d+\.\d{6}\) [a-z0-9]+ [0-9A-F]{3}#(?:[0-9A-F]{2}){0,8}(?: [RT])?$")


def test_candump_log_follows_can_utils_format(logs):
    lines = logs[".log"][0].read_text().splitlines()
    assert len(lines) == 9000 and all(CANDUMP_LINE.match(line) for line in lines)


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils not installed")
def test_can_utils_parses_every_frame_of_the_log(logs):
    # log2asc reads the log with the same parser as canplayer
    out = subprocess.run(["log2asc", "-I", str(logs[".log"][0]), "vcan0"], capture_output=True, text=True, check=True)
    assert out.stdout.count(" Rx ") == 9000


def test_seed_makes_simulate_reproducible(tmp_path):
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    for path in (a, b):
        cli("simulate", X_AXIS, "--duration", "0.5", "--seed", "11", "--output", str(path))
    assert a.read_bytes() == b.read_bytes()


def test_bad_fault_spec_and_unknown_drive_are_errors(tmp_path):
    for spec, message in (("jam:lots@1s", "jam"), ("q-axis=jam:2Nm@1s", "no drive 'q-axis'")):
        out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "simulate", X_AXIS, "--duration", "1",
                              "--fault", spec, "--output", str(tmp_path / "x.log")], capture_output=True, text=True)
        assert out.returncode == 64 and message in out.stderr


def test_a_denormal_inertia_is_refused_before_a_healthy_log_is_judged(logs, tmp_path):
    # issue 14 item 6: J 1e-320 was accepted, and the healthy log then raised "unidentifiable"
    profile = tmp_path / "x-axis.yaml"
    shutil.copy(DRIVES / "dcdiag.dbc", tmp_path / "dcdiag.dbc")
    text = (DRIVES / "x-axis.yaml").read_text()
    profile.write_text(re.sub(r"(?m)^(\s*J:).*$", r"\1 1e-320", text, count=1))
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "replay", str(logs[".log"][0]),
                          "--profiles", str(profile)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 78, out.stdout + out.stderr
    assert "motor.J" in out.stderr and "unidentifiable" not in out.stdout + out.stderr


def edited_log(source, path, shift_after=None, shift=0.0, silent=(2.0, 2.5), extra=()):
    """The healthy log with the x-axis's TPDOs missing in ``silent`` (SYNC goes on), its clock
    shifted by ``shift`` from ``shift_after`` s on, and ``extra`` lines inserted after 1 s."""
    lines, inserted = [], False
    for line in source.read_text().splitlines():
        t = float(line.split()[0][1:-1])
        frame_id = line.split()[2].split("#")[0]
        if silent[0] <= t < silent[1] and frame_id != "080":
            continue
        if t >= 1.0 and not inserted:
            lines += list(extra)
            inserted = True
        if shift_after is not None and t >= shift_after:
            line = f"({t + shift:.6f}) " + line.split(" ", 1)[1]
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")
    return path


def replayed(log, tmp_path):
    report = tmp_path / "r.json"
    cli("replay", str(log), "--profiles", X_AXIS, "--report", str(report))
    data = json.loads(report.read_text())
    return data, [(f["kind"], f["raised_offset"], f["cleared_offset"]) for f in data["drives"][0]["faults"]]


def test_a_frame_stamped_an_hour_ahead_or_at_inf_blinds_nothing(logs, tmp_path):
    # issue 14 item 3: one such frame gave a false "no data" cleared before it was raised,
    # and silence checks stopped for the rest of the log: the silence at 2 s went unreported
    log = edited_log(logs[".log"][0], tmp_path / "outliers.log",
                     extra=["(3601.000000) vcan0 123#00", "(inf) vcan0 124#00"])
    data, faults = replayed(log, tmp_path)
    assert data["log_clock"] == {"outliers": 2, "steps_back": 0, "leaps_forward": 0}
    ((kind, raised, cleared),) = faults
    assert kind == "no_data" and 2.0 < raised < 2.1 and 2.5 <= cleared < 2.51


def test_a_step_back_of_the_logs_clock_does_not_blind_silence_detection(logs, tmp_path):
    # the recorder's clock set back 30 s at 1.5 s: the silence at 2 s (by the log's own spacing) is reported
    log = edited_log(logs[".log"][0], tmp_path / "stepped.log", shift_after=1.5, shift=-30.0,
                     silent=(2.0, 2.5))
    data, faults = replayed(log, tmp_path)
    assert data["log_clock"]["steps_back"] == 1
    ((kind, raised, cleared),) = faults
    # the first frame after the step takes the clock's time, 1 ms before its own spacing would put it
    assert kind == "no_data" and 2.0 < raised < 2.1 and 2.498 <= cleared < 2.51
