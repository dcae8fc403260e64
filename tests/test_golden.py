"""Golden files of whole outputs, as cantools tests its command line: `check`, `replay`, `--help`.

Each output is compared line for line with a file under tests/golden/, so a
change to what a user reads shows in review as a change to that file.  The
numbers in them are checked by hand elsewhere (test_cli_profiles.py,
test_replay.py, test_logfiles.py); here it is the whole text that may not
drift.  Paths of this checkout are written as a placeholder.

After a change on purpose: ``DCDIAG_UPDATE_GOLDEN=1 pytest tests/test_golden.py``
rewrites the files; read the diff before committing it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from .conftest import DRIVES, REPO

GOLDEN = REPO / "tests" / "golden"
UPDATE = os.environ.get("DCDIAG_UPDATE_GOLDEN") == "1"


def run(*argv, cwd=REPO):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CAN_", "JOURNAL_STREAM"))}
    env["COLUMNS"] = "100"  # argparse wraps help to the terminal's width
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", *argv], capture_output=True, text=True,
                         env=env, cwd=cwd, timeout=120)
    return out


def normalised(text: str, tmp_path=None) -> str:
    text = text.replace(str(REPO), "<repo>")
    if tmp_path is not None:
        text = text.replace(str(tmp_path), "<tmp>")
    return text


def assert_golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if UPDATE:
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"no golden file {path}: run with DCDIAG_UPDATE_GOLDEN=1 once, and read it"
    assert text.splitlines() == path.read_text(encoding="utf-8").splitlines()


def test_check_of_the_shipped_profiles():
    out = run("check", "drives", "drives/paper")
    assert out.returncode == 0 and out.stderr == ""
    assert_golden("check.txt", normalised(out.stdout))


def test_check_of_a_broken_profile(tmp_path):
    bad = tmp_path / "x-axis.yaml"
    bad.write_text((DRIVES / "x-axis.yaml").read_text().replace("gamma:", "gama:"))
    out = run("check", str(bad))
    assert out.returncode == 78 and out.stdout == ""
    assert_golden("check-error.txt", normalised(out.stderr, tmp_path))


def test_replay_of_a_jam(tmp_path):
    log = tmp_path / "jam.log"
    made = run("simulate", "drives/x-axis.yaml", "--duration", "3", "--seed", "5", "--fault", "jam:5Nm@1s-2s",
               "--output", str(log))
    assert made.returncode == 0, made.stderr
    out = run("replay", str(log), "--profiles", "drives/x-axis.yaml")
    assert out.returncode == 0 and out.stderr == ""
    assert_golden("replay.txt", normalised(made.stdout + out.stdout, tmp_path))


@pytest.mark.parametrize("command", ["", "check", "dbc", "replay", "simulate", "monitor", "calibrate", "figure1"])
def test_help(command):
    out = run(*([command] if command else []), "--help")
    assert out.returncode == 0 and out.stderr == ""
    assert_golden(f"help{'-' + command if command else ''}.txt", normalised(out.stdout))
