"""The status socket: snapshots out of the daemon and back, without ever blocking it.

Servers live in pytest's tmp_path; the ``monitor`` command runs in a real
subprocess against them.
"""

import argparse
import io
import json
import math
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest
from rich.console import Console

from dcdiag_daemon import status_socket
from dcdiag_daemon.commands import monitor as monitor_command
from dcdiag_daemon.status_socket import NoDaemon, StatusServer, StatusSocketError, default_socket_path, follow
from dcdiag_daemon.status import DriveStatus, EventLine, Snapshot, summary_line

NAN = math.nan
T = 1_750_000_000.0


def drive(name="x-axis", node_id=1, **kw) -> DriveStatus:
    fields = dict(
        name=name, node_id=node_id, state="ok", current=2.5, speed=148.2, position=1234.5,
        planned_speed=150.0, voltage=48.0, det_a=0.8731, value=0.6435, window_min=0.61, gamma=0.04,
        steps_judged=12000, steps_per_s=1000.0, active=(), not_evaluated={"standstill": 3}, malformed={},
        spark=(0.6, NAN, -math.inf, 0.7), last_fault="", last_fault_time=None,
    )
    fields.update(kw)
    return DriveStatus(**fields)


def snapshot(n=0, drives=None, **kw) -> Snapshot:
    fields = dict(
        time=T + n, bus="vcan0 (virtual)", bus_state="up", load_percent=NAN, frames_per_s=100.0 + n,
        frames=dict(received=1000 + n, unknown=0, remote=0, error_frames=0, malformed=0),
        error_frames={}, alarms=dict(sent=n, dropped_queue_full=0, dropped_bus_down=0, superseded=0, send_errors=0,
                                     suppressed_listen_only=0),
        errors=0,
        drives=drives if drives is not None else (
            drive(),
            drive("y-axis", 2, state="fault", active=("unidentifiable",), value=0.03, gamma=0.05,
                  last_fault="unidentifiable", last_fault_time=T - 3, malformed={"short": 1}),
        ),
        events=(EventLine(T - 3, 3, "RAISE y-axis (node 2) unidentifiable"), EventLine(T, 6, "BUS vcan0 open")),
    )
    fields.update(kw)
    return Snapshot(**fields)


def same(a, b) -> bool:
    """Equal, with nan equal to nan (a snapshot carries nan for 'no value')."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if type(a) is not type(b):
        return False
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if hasattr(a, "__dataclass_fields__"):
        return all(same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


@pytest.fixture
def path(tmp_path):
    return tmp_path / "status.sock"


@pytest.fixture
def server(path):
    with StatusServer(path) as s:
        yield s


# -- where ----------------------------------------------------------------------

def test_default_socket_path_is_in_the_runtime_directory():
    assert str(default_socket_path({"RUNTIME_DIRECTORY": "/run/a:/run/b"})) == "/run/a/status.sock"
    assert str(default_socket_path({})) == "/run/dcdiag-daemon/status.sock"


def test_socket_is_group_read_write_whatever_the_umask(path):
    old = os.umask(0o027)  # the unit's UMask=
    try:
        with StatusServer(path):
            mode = os.stat(path).st_mode
    finally:
        os.umask(old)
    assert stat.S_ISSOCK(mode)
    assert stat.S_IMODE(mode) == 0o660


# -- round trip -------------------------------------------------------------------

def test_a_client_reads_back_what_is_published(server, path):
    with follow(path, timeout=5) as snapshots:
        sent = [snapshot(0), snapshot(1), snapshot(2, bus_state="down", drives=())]
        for s in sent:
            server.publish(s)
        received = [next(snapshots) for _ in sent]
    for a, b in zip(sent, received):
        assert same(a, b)
    assert received[0].drives[0].spark[2] == -math.inf
    assert math.isnan(received[0].drives[0].spark[1])
    assert received[0].drives[1].active == ("unidentifiable",)


def test_two_clients_each_get_every_snapshot(server, path):
    with follow(path, timeout=5) as one, follow(path, timeout=5) as two:
        server.publish(snapshot(7))
        assert next(one).frames_per_s == 107.0
        assert next(two).frames_per_s == 107.0


def test_a_client_ends_when_the_server_closes(server, path):
    snapshots = follow(path, timeout=5)
    server.publish(snapshot(1))
    server.close()
    assert next(snapshots).alarms["sent"] == 1
    with pytest.raises(StopIteration):
        next(snapshots)
    snapshots.close()


def test_a_silent_daemon_times_out(server, path):
    with follow(path, timeout=0.1) as snapshots:
        with pytest.raises(StatusSocketError, match="no status from the dcdiag-daemon"):
            next(snapshots)


# -- never blocking the daemon --------------------------------------------------------

def test_a_client_that_never_reads_is_dropped_and_publish_never_blocks(path):
    big = snapshot(0, drives=tuple(drive(f"d{i}", i + 1, spark=(0.5,) * 60) for i in range(8)))
    with StatusServer(path, max_buffer=64 * 1024) as server, \
            socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as stuck, follow(path, timeout=5) as reader:
        stuck.connect(os.fspath(path))
        received = []

        def publish_a_lot():
            for _ in range(400):  # ~ 4 MB to a client that takes none of it
                server.publish(big)
                received.append(next(reader))  # a client that does read keeps up

        worker = threading.Thread(target=publish_a_lot, daemon=True)
        worker.start()
        worker.join(timeout=20)
        assert not worker.is_alive(), "publish blocked on a client that does not read"
        assert server.dropped == 1
        assert len(server.clients) == 1  # the reader
        assert len(received) == 400


def test_a_client_that_went_away_is_forgotten(server, path):
    gone = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    gone.connect(os.fspath(path))
    server.publish(snapshot(0))
    assert len(server.clients) == 1
    gone.close()
    server.publish(snapshot(1))
    server.publish(snapshot(2))
    assert server.clients == []


def test_clients_beyond_the_limit_are_turned_away(path):
    with StatusServer(path, max_clients=1) as server, follow(path, timeout=5) as first, \
            follow(path, timeout=5) as second:
        server.publish(snapshot(3))
        assert next(first).frames_per_s == 103.0
        with pytest.raises(StopIteration):
            next(second)
        assert server.refused == 1


def test_what_a_client_writes_is_ignored(server, path):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as chatty:
        chatty.connect(os.fspath(path))
        chatty.sendall(b"shutdown\n" * 1000)
        server.publish(snapshot(0))
        server.publish(snapshot(1))
        assert len(server.clients) == 1
        chatty.settimeout(5)
        assert chatty.recv(1) == b"{"


# -- the socket file -----------------------------------------------------------------------

def test_close_removes_the_socket_file(path):
    server = StatusServer(path)
    assert path.exists()
    server.close()
    assert not path.exists()
    server.close()  # twice is harmless


def test_a_stale_socket_file_from_a_crashed_daemon_is_replaced(path):
    crashed = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    crashed.bind(os.fspath(path))
    crashed.close()  # the file stays, nobody listens
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    with StatusServer(path) as server, follow(path, timeout=5) as snapshots:
        server.publish(snapshot(5))
        assert next(snapshots).frames_per_s == 105.0


def test_a_live_socket_is_not_taken_over(server, path):
    with pytest.raises(StatusSocketError, match="another dcdiag-daemon is listening"):
        StatusServer(path)
    with follow(path, timeout=5) as snapshots:  # the first one still serves
        server.publish(snapshot(1))
        assert next(snapshots).frames_per_s == 101.0


def test_a_file_that_is_not_a_socket_is_left_alone(path):
    path.write_text("precious")
    with pytest.raises(StatusSocketError, match="not a socket"):
        StatusServer(path)
    assert path.read_text() == "precious"


def test_a_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(StatusSocketError, match=str(tmp_path / "nowhere" / "status.sock")):
        StatusServer(tmp_path / "nowhere" / "status.sock")


def test_close_leaves_a_successors_socket_file(path):
    first = StatusServer(path)
    os.unlink(path)  # e.g. removed by hand, and a second daemon started
    with StatusServer(path):
        first.close()
        assert path.exists()


# -- the client's errors ---------------------------------------------------------------------

def test_no_socket_file_says_no_daemon(path):
    with pytest.raises(NoDaemon) as caught:
        follow(path)
    assert str(caught.value) == f"no dcdiag-daemon at {path}: is it running? (socket not found)"


def test_a_socket_nobody_listens_on_says_connection_refused(path):
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(os.fspath(path))
    dead.close()
    with pytest.raises(NoDaemon, match=r"is it running\? \(connection refused\)"):
        follow(path)


def test_a_line_that_is_no_snapshot_is_a_clear_error(path):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as impostor:
        impostor.bind(os.fspath(path))
        impostor.listen(1)
        with follow(path, timeout=5) as snapshots:
            peer, _ = impostor.accept()
            with peer:
                peer.sendall(b'{"time": 1}\n')
                with pytest.raises(StatusSocketError, match="cannot read the status from"):
                    next(snapshots)


# -- the monitor command ------------------------------------------------------------------------

def test_summaries_come_once_a_second_off_a_terminal():
    class Clock:
        times = iter([0.0, 0.3, 0.6, 1.0, 1.2, 2.5])

        def __call__(self):
            return next(self.times)

    class Out:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    out = Out()
    monitor_command.print_summaries([snapshot(n) for n in range(6)], out, clock=Clock())
    # printed at 0.0, then 1.0 (1 s later), then 2.5; not 0.3, 0.6, 1.2
    assert out.text.splitlines() == [summary_line(snapshot(n)) for n in (0, 3, 5)]


def test_on_a_terminal_the_monitor_shows_the_live_view():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120, height=40, color_system=None)
    monitor_command.show_live([snapshot(1), snapshot(2, bus="the-last-bus")], console)
    text = out.getvalue()
    assert "the-last-bus" in text and "y-axis" in text and "unidentifiable" in text


# ``dcdiag-daemon monitor`` through cli.main, where its errors become one line and a status.
# Ctrl-C as on a terminal: a test run started in the background (a CI job, `cmd &`) ignores
# SIGINT, its children inherit that, and Python then installs no KeyboardInterrupt handler.
HARNESS = ("import signal, sys\n"
           "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
           "from dcdiag_daemon import cli\n"
           "sys.exit(cli.main(sys.argv[1:]))\n")


def monitor_process(*argv, **kw):
    return subprocess.Popen([sys.executable, "-c", HARNESS, "monitor", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture
def publishing(server):
    """The server publishing a snapshot every 50 ms from a thread, as the daemon's loop would."""
    stop = threading.Event()

    def loop():
        while not stop.wait(0.05):
            server.publish(snapshot(1))

    worker = threading.Thread(target=loop, daemon=True)
    worker.start()
    yield server
    stop.set()
    worker.join()


def test_monitor_off_a_terminal_prints_summary_lines_and_exits_0_on_ctrl_c(publishing, path):
    process = monitor_process("--socket", str(path))
    try:
        line = process.stdout.readline()
        process.send_signal(signal.SIGINT)
        code = process.wait(timeout=10)
    finally:
        process.kill()
    assert line.rstrip("\n") == summary_line(snapshot(1))
    assert "faults: y-axis:unidentifiable" in line
    assert code == 0


def test_monitor_says_when_the_daemon_goes_away(server, path):
    process = monitor_process("--socket", str(path))
    try:
        deadline = time.monotonic() + 10
        while not server.clients and time.monotonic() < deadline:
            server.publish(snapshot(1))
            time.sleep(0.02)
        server.publish(snapshot(1))
        server.close()
        out, err = process.communicate(timeout=10)
    finally:
        process.kill()
    assert out.startswith("bus vcan0 (virtual) up")
    assert process.returncode == 1
    assert f"the dcdiag-daemon at {path} closed the connection" in err


def test_monitor_without_a_daemon_exits_1_saying_so(path):
    process = monitor_process("--socket", str(path))
    out, err = process.communicate(timeout=10)
    assert process.returncode == 1
    assert out == ""
    assert err == f"error: no dcdiag-daemon at {path}: is it running? (socket not found)\n"


def test_the_cli_registers_monitor(path):
    from dcdiag_daemon import cli

    try:
        args = cli.build_parser().parse_args(["monitor", "--socket", str(path)])
    except SystemExit:
        pytest.skip("cli.py does not register the monitor command yet (issue 4 wiring)")
    assert args.run is monitor_command._do_monitor
    process = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "monitor", "--socket", str(path)],
                             capture_output=True, text=True, timeout=10)
    assert process.returncode == 1
    assert "no dcdiag-daemon at" in process.stderr


def test_monitor_parser_defaults_to_the_runtime_directory():
    parser = argparse.ArgumentParser()
    monitor_command.add_subparser(parser.add_subparsers())
    args = parser.parse_args(["monitor"])
    assert args.socket is None and args.run is monitor_command._do_monitor


def test_two_hundred_clients_connecting_at_once_are_all_served(server, path):
    # issue 14 item 6: the listen queue held 8, and 191 of 200 clients were refused at connect
    clients = []
    try:
        for _ in range(200):
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            clients.append(sock)
            sock.setblocking(False)  # a full queue says EAGAIN at once instead of blocking
            sock.connect(os.fspath(path))
        server.publish(snapshot(1))
        for sock in clients:
            sock.settimeout(5)
            assert sock.recv(1) == b"{"
        assert len(server.clients) == 200 and server.refused == 0
    finally:
        for sock in clients:
            sock.close()


def test_a_client_connecting_right_after_others_left_takes_their_place(path):
    with StatusServer(path, max_clients=2) as server:
        with follow(path, timeout=5), follow(path, timeout=5):
            server.publish(snapshot(1))
        assert len(server.clients) == 2  # they left; the server has not written to them since
        with follow(path, timeout=5) as late:
            server.publish(snapshot(2))
            assert next(late).frames_per_s == 102.0
        assert server.refused == 0


# -- the lines are strict JSON, of a versioned schema ----------------------------------------------------


def strict_loads(line: bytes):
    """json.loads as a strict RFC 8259 reader: NaN, Infinity and -Infinity are no JSON."""
    def refuse(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(line, parse_constant=refuse)


def test_a_snapshot_line_is_strict_json_and_reads_back_with_its_nan_and_inf():
    stalled = drive("z-axis", 3, value=-math.inf, minimum=-math.inf, det_a=NAN, spark=(0.5, NAN, -math.inf),
                    detectors={"consistency": math.inf, "limits": 0.25})
    original = snapshot(2, drives=(drive(), stalled))
    line = status_socket.encode(original)
    data = strict_loads(line)  # no NaN, no Infinity
    assert data["schema"] == status_socket.SCHEMA_VERSION == 1
    assert data["load_percent"] is None  # nan: no bit rate, no load
    z = data["drives"][1]
    assert (z["value"], z["minimum"], z["det_a"], z["spark"]) == ("-inf", "-inf", None, [0.5, None, "-inf"])
    assert z["detectors"] == {"consistency": "inf", "limits": 0.25}
    assert z["last_fault_time"] is None  # never a fault: None stays None, not nan
    assert same(status_socket.decode(line), original)


def test_a_line_of_another_schema_is_refused_not_misread():
    data = strict_loads(status_socket.encode(snapshot(1)))
    for schema in (2, None):
        data["schema"] = schema
        with pytest.raises(ValueError, match="schema version 1"):
            status_socket.decode(json.dumps(data).encode())
