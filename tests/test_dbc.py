"""``dcdiag-daemon dbc``: the machine's DBC, read by cantools against frames from ``simulate``.

The COB-IDs expected are CiA 301's predefined connection set, worked out
here: TPDO1 at 0x180 + node id, TPDO2 at 0x280 + node id, EMCY (the alarm)
at 0x080 + the daemon's node id, SYNC at 0x080.
"""

from __future__ import annotations

import subprocess
import sys

import can
import cantools
import pytest

from dcdiag_daemon import cli

from .conftest import DRIVES

SHIPPED = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))


@pytest.fixture(scope="module")
def machine(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dbc")
    dbc = folder / "machine.dbc"
    assert cli.main(["dbc", str(DRIVES), "-o", str(dbc), "--node-id", "0x7e"]) == 0
    log, alarms = folder / "run.log", folder / "alarms.log"
    assert cli.main(["simulate", str(DRIVES), "--duration", "3", "--seed", "5", "--fault", "x-axis=jam:5Nm@1s-2s",
                     "--output", str(log)]) == 0
    assert cli.main(["replay", str(log), "--profiles", str(DRIVES), "--output", str(alarms)]) == 0
    return cantools.database.load_file(str(dbc)), dbc, log, alarms


def test_every_drive_frame_is_at_its_cob_id(machine):
    db = machine[0]
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {"SYNC": 0x080, "DcdiagAlarm": 0x080 + 0x7E, "DcdiagHeartbeat": 0x700 + 0x7E,
                   "TPDO1_x_axis": 0x180 + 1, "TPDO2_x_axis": 0x280 + 1,
                   "TPDO1_y_axis": 0x180 + 2, "TPDO2_y_axis": 0x280 + 2,
                   "TPDO1_z_axis": 0x180 + 3, "TPDO2_z_axis": 0x280 + 3}
    assert {n.name for n in db.nodes} == {"Dcdiag", "x_axis", "y_axis", "z_axis"}


def test_cantools_decodes_every_simulated_frame_as_the_shipped_dbc_does(machine):
    db, _, log, _ = machine
    frames = 0
    for msg in can.LogReader(str(log)):
        message = db.get_message_by_frame_id(msg.arbitration_id)
        if message.name == "SYNC":
            continue
        node = {"x_axis": 1, "y_axis": 2, "z_axis": 3}[message.senders[0]]  # the profiles' node ids
        reference = SHIPPED.decode_message(msg.arbitration_id - node, msg.data)
        assert db.decode_message(msg.arbitration_id, msg.data) == reference
        frames += 1
    assert frames == 2 * 3 * 3000  # two TPDOs of three drives, 3000 steps of 1 ms


def test_the_alarm_frames_decode_as_the_daemons_alarms(machine):
    db, _, _, alarms = machine
    decoded = [db.decode_message(m.arbitration_id, m.data) for m in can.LogReader(str(alarms))]
    # first the error reset every start sends (README: what a master sees), then the jammed x-axis, node 1
    start, *faults = decoded
    assert start["ErrorCode"] == 0 and start["DriveId"] == 0 and str(start["Fault"]) == "cleared"
    assert faults and all(d["DriveId"] == 1 for d in faults)
    assert str(faults[0]["Fault"]) == "unidentifiable"


def test_the_heartbeat_decodes_as_cia_301_nmt_states(machine):
    db = machine[0]
    # CiA 301: 0x700 + node id, one byte; 0x00 the boot-up message, 0x05 operational
    assert str(db.decode_message(0x77E, b"\x00")["NmtState"]) == "boot_up"
    assert str(db.decode_message(0x77E, b"\x05")["NmtState"]) == "operational"


def test_cantools_own_decode_command_reads_the_bus(machine):
    _, dbc, log, _ = machine
    lines = log.read_text().splitlines()[:4]  # SYNC, and the frames of the first step
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
                         input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "Unknown frame id" not in out.stdout
    assert "TPDO1_x_axis(" in out.stdout or "TPDO2_x_axis(" in out.stdout


def test_a_profile_without_frames_is_refused(capsys):
    assert cli.main(["dbc", str(DRIVES / "paper" / "figure1.yaml")]) == 78
    assert "frames: is required" in capsys.readouterr().err
