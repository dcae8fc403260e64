"""profile new: a commented scaffold that check reads, and that calibrate and identify then edit."""

import subprocess
import sys

import cantools

from dcdiag_daemon.profiles import load_profile

from .conftest import DRIVES


def cli(*args, cwd, status=0):
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True,
                         timeout=120, cwd=cwd)
    assert out.returncode == status, out.stderr
    return out


def test_a_scaffold_with_the_shipped_layout_checks_and_names_the_next_steps(tmp_path):
    cli("profile", "new", "spindle", "--node", "9", cwd=tmp_path)
    text = (tmp_path / "spindle.yaml").read_text()
    assert "FILL IN" in text and "identify move.log --profile spindle.yaml --write" in text
    assert (tmp_path / "dcdiag.dbc").is_file()
    assert "spindle (node 9): ok" in cli("check", "spindle.yaml", cwd=tmp_path).stdout
    profile = load_profile(tmp_path / "spindle.yaml")
    # the layout moves with the node id: TPDO1 at 0x180 + 9, as cantools reads the shipped DBC
    db = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
    assert db.get_message_by_name(profile.frames.speed.message).frame_id + profile.frames.id_offset == 0x189
    # calibrate --write recognises the provisional gamma comment as its own to replace
    assert "# Provisional" in text


def test_a_scaffold_for_another_dbc_guesses_roles_by_signal_names(tmp_path):
    dbc = tmp_path / "odrive.dbc"
    dbc.write_text('''VERSION ""
BS_:
BU_: X
BO_ 9 Encoder: 8 X
 SG_ Pos_Estimate : 0|32@1- (0.001,0) [-1000000|1000000] "rad" X
 SG_ Vel_Estimate : 32|32@1- (0.001,0) [-100000|100000] "rad/s" X
BO_ 20 Iq: 8 X
 SG_ Iq_Measured : 0|32@1- (0.001,0) [-1000|1000] "A" X
 SG_ Vel_Setpoint : 32|32@1- (0.001,0) [-100000|100000] "rad/s" X
''')
    out = cli("profile", "new", "odrive", "--node", "3", "--dbc", "odrive.dbc", cwd=tmp_path, status=64)
    assert "names no signal for current" in out.stderr  # "Iq" says current to a person, not to a name match
    dbc.write_text(dbc.read_text().replace("Iq_Measured", "Current_Measured"))
    cli("profile", "new", "odrive", "--node", "3", "--dbc", "odrive.dbc", cwd=tmp_path)
    text = (tmp_path / "odrive.yaml").read_text()
    assert "current: Iq.Current_Measured" in text and "planned_speed: Iq.Vel_Setpoint" in text
    assert "# voltage: MESSAGE.SIGNAL" in text and "#   Encoder.Pos_Estimate" in text
    assert "odrive (node 3): ok" in cli("check", "odrive.yaml", cwd=tmp_path).stdout


def test_an_existing_file_is_never_overwritten_and_bad_arguments_are_usage_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("mine\n")
    assert "exists" in cli("profile", "new", "a", "--node", "1", cwd=tmp_path, status=64).stderr
    assert (tmp_path / "a.yaml").read_text() == "mine\n"
    assert "node id" in cli("profile", "new", "b", "--node", "200", cwd=tmp_path, status=64).stderr
    assert "no such file" in cli("profile", "new", "b", "--node", "2", "--dbc", "x.dbc", cwd=tmp_path,
                                 status=64).stderr
