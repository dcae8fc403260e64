"""A corpus of broken profiles: each case its exit status and the words its one line must hold.

The cases are issue 15's (and more), each a small edit of a shipped profile.
`check` runs in-process through ``cli.main``, as the command line does, so an
exception that escapes is a failed test; the cases that could hang (a FIFO)
or need another user (a folder of mode 000) run as a child process.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dcdiag_daemon import cli

from .conftest import DRIVES

X_AXIS = (DRIVES / "x-axis.yaml").read_text(encoding="utf-8")
EX_CONFIG = os.EX_CONFIG


def edited(old: str, new: str) -> str:
    assert old in X_AXIS, old
    return X_AXIS.replace(old, new, 1)


CASES = {
    # name: (profile text or bytes, the words of the line)
    "wrong unit": (edited("R: 0.9 ohm", "R: 0.9 mH"), ["motor.R:", "'mH' is not a resistance"]),
    "article": (edited("L: 6.5 mH", "L: 6.5 ohm"), ["motor.L:", "'ohm' is not an inductance"]),
    "400-digit R": (edited("R: 0.9 ohm", "R: " + "9" * 400), ["motor.R:", "400 digits", "beyond any resistance"]),
    "400-digit node id": (edited("node_id: 1", "node_id: " + "9" * 400), ["node_id:", "from 1 to 127",
                                                                          "(400 characters)"]),
    "kfr 1e308": (edited("kfr: 0.3e-3 N*m*s/rad", "kfr: 1e308"), ["step:", "J/kfr", "1 - T*kfr/J"]),
    "denormal J": (edited("J: 1.5e-3 kg*m^2", "J: 1e-320"), ["motor.J:", "smallest normal number"]),
    "denormal by prefix": (edited("L: 6.5 mH", "L: 1e-306 mH"), ["motor.L:", "smallest normal number"]),
    "YAML inf": (edited("R: 0.9 ohm", "R: 1e400"), ["motor.R:", "expected a resistance > 0"]),
    "YAML nan": (edited("R: 0.9 ohm", "R: .nan"), ["motor.R:", "expected a resistance > 0"]),
    "tolerance beyond float": (X_AXIS + "calibration:\n  R: [0.9, 1" + "0" * 400 + "]\n",
                               ["calibration.R:", "finite factors"]),
    "typo of a required key": (edited("gamma: 0.452", "gama: 0.452"),
                               ["criterion.gama: unknown key; did you mean gamma?"]),
    "typo of an optional key": (edited("sync: true", "synk: true"), ["frames.synk: unknown key; did you mean sync?"]),
    "unknown key far from any": (X_AXIS + "colour: red\n", ["colour: unknown key; expected one of:"]),
    "a key that is no string": (X_AXIS + "1: one\n", ["1: unknown key"]),
    "duplicate key": (edited("  L: 6.5 mH\n", "  L: 6.5 mH\n  R: 2 ohm\n"),
                      [":7: motor.R: given twice, at lines 5 and 7; keep one"]),
    "deep nesting": ("name: " + "[" * 10_000 + "]" * 10_000 + "\n", [":1: name: nested deeper than 32 levels"]),
    "alias bomb": ("a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
                   + "".join(f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n"
                             for i in range(9)), [":2: b: alias *a: aliases are not allowed"]),
    "syntax error": (edited("  L: 6.5 mH", "  L: : 6.5 mH"), [":6:6: motor.L: not valid YAML: mapping values "
                                                               "are not allowed here"]),
    "unclosed flow": (edited("  L: 6.5 mH", "  L: [6.5 mH"), ["motor.L: not valid YAML:", "flow sequence"]),
    "tab": (edited("  R: 0.9 ohm", "\tR: 0.9 ohm"), [":5:1: motor: not valid YAML:", "'\\t'"]),
    "control character": (edited("name: x-axis", "name: x\x07axis"), [":2: not valid YAML: character 0x0007"]),
    "two documents": (X_AXIS + "---\nname: again\n", ["not valid YAML: but found another document"]),
    "not UTF-8": (X_AXIS.encode().replace(b"name: x-axis", b"name: x\xffaxis"),
                  [":2: not UTF-8: byte 0xff at offset", f"offset {len(X_AXIS.splitlines()[0]) + 8}"]),
    "empty file": ("", ["(top level): expected a mapping, got None"]),
    "a list": ("- 1\n- 2\n", ["(top level): expected a mapping"]),
    "50 MB": ("a: 1\n" * 20_000, ["larger than 64 KiB"]),
    "bad date": (X_AXIS + "when: 2001-02-30\n", ["not valid YAML: day is out of range for month"]),
}


@pytest.mark.parametrize("name", CASES)
def test_a_broken_profile_is_one_line_naming_file_and_key(name, tmp_path, capsys):
    content, words = CASES[name]
    shutil.copy(DRIVES / "dcdiag.dbc", tmp_path)
    path = tmp_path / "broken.yaml"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    status = cli.main(["check", str(path)])
    out, err = capsys.readouterr()
    assert status == EX_CONFIG, err
    assert out == "" and err.startswith(f"error: {path}") and err.count("\n") == 1, err
    for word in words:
        assert word in err


def check_in_child(*paths, without_dac_override=False):
    # root passes any folder's mode: without CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH it does not
    prefix = ["setpriv", "--bounding-set=-dac_override,-dac_read_search"] if without_dac_override else []
    return subprocess.run([*prefix, sys.executable, "-m", "dcdiag_daemon", "check", *map(str, paths)],
                          capture_output=True, text=True, timeout=60)


def test_a_fifo_as_profile_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "profile.yaml"
    os.mkfifo(fifo)
    out = check_in_child(fifo)  # a hang is the timeout's failure
    assert out.returncode == EX_CONFIG
    assert out.stderr == f"error: {fifo}: cannot read: not a regular file but a FIFO\n"
    out = check_in_child("/dev/zero")  # a file without end
    assert out.returncode == EX_CONFIG and "not a regular file but a character device" in out.stderr
    # and in a folder of profiles
    for name in ("x-axis.yaml", "dcdiag.dbc"):
        shutil.copy(DRIVES / name, tmp_path)
    out = check_in_child(tmp_path)
    assert out.returncode == EX_CONFIG and "not a regular file but a FIFO" in out.stderr


def test_a_folder_of_mode_000_is_refused_naming_it(tmp_path):
    root = os.geteuid() == 0
    if root and shutil.which("setpriv") is None:
        pytest.skip("root passes mode 000, and setpriv (util-linux) is not here to drop that right")
    folder = tmp_path / "profiles"
    folder.mkdir()
    shutil.copy(DRIVES / "x-axis.yaml", folder)
    folder.chmod(0o000)
    try:
        for path in (folder, folder / "x-axis.yaml"):
            out = check_in_child(path, without_dac_override=root)
            assert out.returncode == EX_CONFIG, out.stderr
            assert out.stderr == f"error: {path}: cannot read: Permission denied\n"
    finally:
        folder.chmod(0o755)


def test_the_shipped_profiles_still_load(capsys):
    assert cli.main(["check", str(DRIVES), str(DRIVES / "paper")]) == 0


@pytest.mark.parametrize("old, new, note", [
    ("J: 1.5e-3 kg*m^2", "J: 2000 kg*m^2", "motor.J = 2000 kg*m^2 is outside 1e-09 to 1000 kg*m^2"),
    ("kM: 0.3 Nm/A", "kM: 0.5 Nm/A", "motor.kE = 0.3 V*s/rad and motor.kM = 0.5 N*m/A differ by more than 10%"),
])
def test_an_implausible_but_workable_number_is_a_note_not_an_error(old, new, note, tmp_path, capsys):
    shutil.copy(DRIVES / "dcdiag.dbc", tmp_path)
    path = tmp_path / "odd.yaml"
    path.write_text(edited(old, new), encoding="utf-8")
    assert cli.main(["check", str(path)]) == 0
    assert f"  note: {note}" in capsys.readouterr().out


# -- DBC files and frame layouts: `check` says what the daemon, replay and simulate would ------------------

DBC = (DRIVES / "dcdiag.dbc").read_text(encoding="utf-8")
Y_AXIS = (DRIVES / "y-axis.yaml").read_text(encoding="utf-8")


def dbc_edited(old: str, new: str) -> str:
    assert old in DBC, old
    return DBC.replace(old, new, 1)


LAYOUT_CASES = {
    # name: (x-axis profile, its DBC (text, bytes, or None: a FIFO), a second profile or None, the words)
    "signal misspelt": (edited("TPDO1.VelocityActual", "TPDO1.VelocityActuel"), DBC, None,
                        ["frames.speed:", "no signal 'VelocityActuel' in message TPDO1"]),
    "message missing": (edited("TPDO2.CurrentActual", "TPDO9.CurrentActual"), DBC, None,
                        ["frames.current:", "no message 'TPDO9'"]),
    "signal beyond its frame": (X_AXIS, dbc_edited(" SG_ CurrentActual : 0|16@1-", " SG_ CurrentActual : 56|16@1-"),
                                None, ["frames.dbc:", "cannot load", "CurrentActual does not fit in message TPDO2"]),
    "garbage": (X_AXIS, "this is not a DBC file at all\n", None,
                ["frames.dbc:", "cannot load", "Invalid syntax at line 1"]),
    "not UTF-8": (X_AXIS, DBC.encode().replace(b"BU_: Drive Dcdiag", b"BU_: Dr\xffive Dcdiag"), None,
                  ["frames.dbc:", "cannot load", "Invalid syntax at line 12"]),
    "empty": (X_AXIS, "", None, ["frames.dbc:", "cannot load"]),
    "a FIFO": (X_AXIS, None, None, ["frames.dbc:", "is not a regular file but a FIFO"]),
    "id_offset beyond 11 bits": (edited("  dbc: dcdiag.dbc\n", "  dbc: dcdiag.dbc\n  id_offset: 0x600\n"), DBC, None,
                                 ["frames.current:", "COB-ID 0x880 (TPDO2's 0x280 + id_offset 0x600) is beyond 11 "
                                  "bits (at most 0x7ff)"]),
    "two drives on one signal": (X_AXIS, DBC, Y_AXIS.replace("  dbc: dcdiag.dbc\n", "  dbc: dcdiag.dbc\n  id_offset: 1\n"),
                                 ["y-axis.yaml: frames.current:", "TPDO2.CurrentActual at COB-ID 0x281 already carries "
                                  "the current of x-axis"]),
}


def layout_case(tmp_path: Path, name: str) -> tuple[list[Path], list[str]]:
    profile, dbc, second, words = LAYOUT_CASES[name]
    dbc_path = tmp_path / "dcdiag.dbc"
    if dbc is None:
        os.mkfifo(dbc_path)
    elif isinstance(dbc, bytes):
        dbc_path.write_bytes(dbc)
    else:
        dbc_path.write_text(dbc, encoding="utf-8")
    paths = [tmp_path / "x-axis.yaml"]
    paths[0].write_text(profile, encoding="utf-8")
    if second is not None:
        paths.append(tmp_path / "y-axis.yaml")
        paths[1].write_text(second, encoding="utf-8")
    return paths, words


@pytest.mark.parametrize("name", LAYOUT_CASES)
def test_check_refuses_what_the_daemon_would_refuse(name, tmp_path, capsys):
    paths, words = layout_case(tmp_path, name)
    assert cli.main(["check", *map(str, paths)]) == EX_CONFIG
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1, err
    for word in words:
        assert word in err


@pytest.mark.parametrize("name", ["signal misspelt", "message missing", "garbage", "id_offset beyond 11 bits",
                                  "two drives on one signal"])
@pytest.mark.parametrize("command", ["daemon", "replay", "simulate"])
def test_daemon_replay_and_simulate_refuse_it_alike(name, command, tmp_path, capsys):
    paths, words = layout_case(tmp_path, name)
    log = tmp_path / "in.log"
    log.write_text("(1700000000.000000) vcan0 080#\n")
    argv = {"daemon": ["--interface", "virtual", "--bus", "corpus", "--state-dir", str(tmp_path), "--profiles"],
            "replay": ["replay", str(log), "--profiles"],
            "simulate": ["simulate", "--duration", "0.1", "--output", str(tmp_path / "out.log"), "--"]}[command]
    assert cli.main([*argv, *map(str, paths)]) == EX_CONFIG
    err = capsys.readouterr().err
    assert all(word in err for word in words), err
    assert not (tmp_path / "out.log").exists()  # simulate wrote no frame


def test_check_names_the_cob_ids_it_will_read(capsys):
    assert cli.main(["check", str(DRIVES / "y-axis.yaml")]) == 0
    # CiA 301 predefined connection set: TPDO1 0x180 + node, TPDO2 0x280 + node; y-axis is node 2
    assert "  COB-IDs TPDO1 0x182, TPDO2 0x282, SYNC 0x080\n" in capsys.readouterr().out
