"""``dcdiag-daemon --bus`` as a process: configuration errors, signals, plain lines."""

import os
import re
import signal
import subprocess
import sys
import time

from dcdiag_daemon import compiled

from .conftest import DRIVES


def daemon(*args, env=None, **kw):
    environment = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    environment.update(env or {})
    return subprocess.Popen([sys.executable, "-m", "dcdiag_daemon", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=environment, **kw)


def test_bad_profile_stops_the_start_with_78_naming_file_and_key(tmp_path):
    bad = tmp_path / "x.yaml"
    text = re.sub(r"gamma: \S+", "gamma: lots", (DRIVES / "x-axis.yaml").read_text())
    bad.write_text(text.replace("dbc: dcdiag.dbc", f"dbc: {DRIVES / 'dcdiag.dbc'}"))
    p = daemon("--bus", "x", "--interface", "virtual", "--profiles", str(bad), "--no-tui")
    out, err = p.communicate(timeout=30)
    assert p.returncode == 78
    assert f"{bad}: criterion.gamma:" in err.strip().splitlines()[-1]


def test_unknown_interface_flag_is_a_usage_error():
    # python-can's own -i/--interface takes a choice of its interfaces: a wrong one is the command line's
    p = daemon("--bus", "x", "--interface", "no-such-thing", "--profiles", str(DRIVES))
    out, err = p.communicate(timeout=30)
    assert p.returncode == 64 and "argument -i/--interface: invalid choice: 'no-such-thing'" in err


def test_channel_from_the_environment_and_a_missing_one():
    p = daemon("--profiles", str(DRIVES), env={"CAN_INTERFACE": "no-such-thing", "CAN_CHANNEL": "x"})
    assert p.communicate(timeout=30)[1].count("unknown CAN interface 'no-such-thing'") == 1
    assert p.returncode == 78  # python-can's configuration, not the command line
    p = daemon("--profiles", str(DRIVES))
    out, err = p.communicate(timeout=30)
    assert p.returncode == 78 and "no CAN channel" in err


def test_sigterm_stops_cleanly_within_a_second_with_plain_journal_lines(tmp_path):
    p = daemon("--bus", "bench", "--interface", "virtual", "--profiles", str(DRIVES), "--no-tui",
               "--state-dir", str(tmp_path))
    deadline = time.monotonic() + 30
    line = p.stderr.readline()
    while "open" not in line and time.monotonic() < deadline:
        line = p.stderr.readline()
    assert line.startswith("<6>BUS bench (virtual) open; judging 3 drives")
    started = time.monotonic()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=10)
    assert time.monotonic() - started < 1.0
    assert p.returncode == 0


def test_under_no_tui_every_line_has_a_priority_and_a_missing_bus_is_said_once(tmp_path):
    # this machine's kernel has no CAN: opening socketcan fails at every retry
    p = daemon("--bus", "vcan9", "--interface", "socketcan", "--profiles", str(DRIVES), "--no-tui",
               "--state-dir", str(tmp_path), "--duration", "3")
    out, err = p.communicate(timeout=30)
    lines = err.strip().splitlines()
    assert lines and all(line.startswith(("<3>", "<4>", "<5>", "<6>")) for line in lines), lines
    assert sum("cannot open" in line for line in lines) == 1


def test_the_journal_says_when_the_per_frame_path_runs_as_plain_python(tmp_path):
    # .ci/run runs the suite on both builds: each asserts its own half
    p = daemon("--bus", "bench", "--interface", "virtual", "--profiles", str(DRIVES), "--no-tui",
               "--state-dir", str(tmp_path), "--duration", "1")
    out, err = p.communicate(timeout=30)
    notes = [line for line in err.splitlines() if "plain Python" in line]
    assert p.returncode == 0
    assert notes == ([] if compiled() else [
        "<4>NOTE the per-frame path runs as plain Python, not compiled at install "
        "(README: The compiled per-frame path)"])
