"""``dcdiag-daemon --bus`` as a process: configuration errors, signals, plain lines."""

import errno
import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest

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


def _kernel_has_can() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as err:
        if err.errno == errno.EAFNOSUPPORT:
            return False
    return True


@pytest.mark.skipif(not _kernel_has_can(), reason="needs a kernel with CAN: without, the daemon exits at once (below)")
def test_under_no_tui_every_line_has_a_priority_and_a_missing_bus_is_said_once(tmp_path):
    # no interface vcan9: opening socketcan fails (ENODEV) at every retry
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


@pytest.mark.skipif(_kernel_has_can(), reason="this kernel opens CAN sockets: the real EAFNOSUPPORT needs one without")
def test_a_kernel_without_can_is_one_line_and_exit_1():
    # the real kernel's refusal (EAFNOSUPPORT, errno 97), not a mock: one line naming what is missing, then exit 1
    # for systemd's Restart=on-failure to try again later, instead of retrying unseen in the process
    p = daemon("-i", "socketcan", "-c", "vcan0", "--profiles", str(DRIVES), "--no-tui")
    out, err = p.communicate(timeout=30)
    lines = [line for line in err.splitlines() if line.strip()]
    assert p.returncode == 1 and "Traceback" not in err
    assert lines[-1] == ("error: BUS socketcan vcan0: this kernel has no SocketCAN (Address family not supported "
                         "by protocol, errno 97): load its CAN modules (modprobe can can_raw vcan) or give another "
                         "-i/--interface")
    assert sum("cannot open" in line for line in lines) == 0
