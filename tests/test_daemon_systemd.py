"""The daemon under systemd's protocols: notify socket, watchdog, reload, stop, history."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from .conftest import DRIVES


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.2)
    yield sock, str(path)
    sock.close()


def messages_until(sock, predicate, timeout=20.0):
    got = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            got.append(sock.recv(4096).decode())
        except socket.timeout:
            continue
        if predicate(got[-1]):
            return got
    raise AssertionError(f"no matching notification in {got}")


def start(tmp_path, notify_path, profiles, watchdog_usec=None):
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["NOTIFY_SOCKET"] = notify_path
    if watchdog_usec:
        env["WATCHDOG_USEC"] = str(watchdog_usec)
    return subprocess.Popen(
        [sys.executable, "-m", "dcdiag_daemon", "--bus", "gw", "--interface", "virtual", "--no-tui",
         "--profiles", str(profiles), "--state-dir", str(tmp_path / "state")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def test_ready_status_watchdog_reload_and_stop(tmp_path, notify_socket):
    sock, path = notify_socket
    profiles = tmp_path / "profiles"
    profiles.mkdir()
    for name in ("x-axis.yaml", "y-axis.yaml"):
        text = (DRIVES / name).read_text().replace("dbc: dcdiag.dbc", f"dbc: {DRIVES / 'dcdiag.dbc'}")
        (profiles / name).write_text(text)
    p = start(tmp_path, path, profiles, watchdog_usec=400_000)
    try:
        got = messages_until(sock, lambda m: "READY=1" in m)
        assert "judging 2 drives on gw (virtual)" in got[-1]
        # WATCHDOG=1 every half of WATCHDOG_USEC (0.2 s): count the pings over about a second
        got = messages_until(sock, lambda m: m == "WATCHDOG=1")
        t0 = time.monotonic()
        pings = 0
        while time.monotonic() - t0 < 1.0:
            try:
                pings += sock.recv(4096) == b"WATCHDOG=1"
            except socket.timeout:
                pass
        assert 3 <= pings <= 7
        got = messages_until(sock, lambda m: m.startswith("STATUS=") and "2 drives" in m)

        # a reload that fails keeps the old profiles and says why
        (profiles / "y-axis.yaml").write_text("name: [broken\n")
        p.send_signal(signal.SIGHUP)
        got = messages_until(sock, lambda m: "READY=1" in m)
        assert any(m.startswith("RELOADING=1") and "MONOTONIC_USEC=" in m for m in got)
        # a good reload: one drive left
        (profiles / "y-axis.yaml").unlink()
        p.send_signal(signal.SIGHUP)
        messages_until(sock, lambda m: "READY=1" in m)
        messages_until(sock, lambda m: m.startswith("STATUS=") and "1 drives" in m)

        p.send_signal(signal.SIGTERM)
        messages_until(sock, lambda m: "STOPPING=1" in m)
        out, err = p.communicate(timeout=10)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0
    assert "<3>RELOAD failed, old profiles kept:" in err and "not valid YAML" in err
    assert "<5>RELOAD done: judging 1 drives" in err


def test_bad_configuration_exits_78_with_the_reason_in_status(tmp_path, notify_socket):
    sock, path = notify_socket
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    p = start(tmp_path, path, bad)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 78
    got = messages_until(sock, lambda m: m.startswith("STATUS="))
    assert f"{bad}: node_id: is required" in got[-1]
    assert f"{bad}: node_id: is required" in err.strip().splitlines()[-1]
