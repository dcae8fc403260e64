"""sd_notify and the watchdog pacer, against real AF_UNIX datagram sockets.

Expected datagrams come from sd_notify(3): newline-separated KEY=VALUE
assignments, READY=1, STATUS=..., RELOADING=1 with MONOTONIC_USEC= (systemd
253's Type=notify-reload), STOPPING=1, WATCHDOG=1; the watchdog rule (ping at
half of WATCHDOG_USEC, not when WATCHDOG_PID names another process) from
sd_watchdog_enabled(3).
"""

from __future__ import annotations

import logging
import os
import socket
import time
import uuid

import pytest

from dcdiag_daemon.notify import Notifier, WatchdogPacer


class Listener:
    """Plays systemd: a bound SOCK_DGRAM socket and the env that names it."""

    def __init__(self, address: str, env_value: str) -> None:
        self.address = address
        self.env = {"NOTIFY_SOCKET": env_value}
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)

    def messages(self) -> list[bytes]:
        """All datagrams queued so far (AF_UNIX sendto queues synchronously)."""
        self.sock.setblocking(False)
        out = []
        while True:
            try:
                out.append(self.sock.recv(65536))
            except BlockingIOError:
                return out

    def one(self) -> bytes:
        got = self.messages()
        assert len(got) == 1, f"expected one datagram, got {got!r}"
        return got[0]

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def listener(tmp_path_factory):
    # tmp_path_factory.mktemp gives a short folder: AF_UNIX paths are
    # limited to 107 bytes, which a long test name in tmp_path can exceed.
    path = str(tmp_path_factory.mktemp("sd") / "notify.sock")
    if len(path.encode()) > 107:
        pytest.skip(f"temporary path too long for AF_UNIX: {path}")
    lst = Listener(path, path)
    yield lst
    lst.close()


@pytest.fixture
def abstract_listener():
    name = f"dcdiag-test-{uuid.uuid4().hex}"
    lst = Listener("\0" + name, "@" + name)
    yield lst
    lst.close()


def assignments(datagram: bytes) -> dict[str, str]:
    lines = datagram.decode("utf-8").split("\n")
    return dict(line.split("=", 1) for line in lines if line)


# -- messages -----------------------------------------------------------------


def test_ready_sends_exactly_ready_1(listener):
    n = Notifier.from_environment(listener.env)
    assert n.enabled
    assert n.ready() is True
    assert listener.one() == b"READY=1"


def test_ready_with_status_sends_both_in_one_datagram(listener):
    Notifier.from_environment(listener.env).ready("watching 4 drives")
    assert assignments(listener.one()) == {"READY": "1", "STATUS": "watching 4 drives"}


def test_status_is_one_line_with_newlines_replaced(listener):
    n = Notifier.from_environment(listener.env)
    n.status("bus can0 open\n4 drives\r\nno fault\n")
    assert listener.one() == b"STATUS=bus can0 open 4 drives no fault"


def test_status_keeps_non_ascii_text_as_utf8(listener):
    Notifier.from_environment(listener.env).status("Motor X: 7.8 Ω")
    assert listener.one() == "STATUS=Motor X: 7.8 Ω".encode("utf-8")


def test_reloading_sends_monotonic_usec_of_clock_monotonic(listener):
    n = Notifier.from_environment(listener.env)
    # time.monotonic_ns() is CLOCK_MONOTONIC on Linux, the clock systemd reads.
    before = time.monotonic_ns() // 1000
    n.reloading()
    after = time.monotonic_ns() // 1000
    got = assignments(listener.one())
    assert set(got) == {"RELOADING", "MONOTONIC_USEC"}
    assert got["RELOADING"] == "1"
    assert before <= int(got["MONOTONIC_USEC"]) <= after


def test_reloading_passes_a_given_clock_value_through(listener):
    Notifier.from_environment(listener.env).reloading(monotonic_usec=123456789)
    assert listener.one() == b"RELOADING=1\nMONOTONIC_USEC=123456789"


def test_stopping_and_watchdog(listener):
    n = Notifier.from_environment(listener.env)
    n.stopping()
    n.watchdog()
    assert listener.messages() == [b"STOPPING=1", b"WATCHDOG=1"]


def test_abstract_namespace_socket_with_at_sign(abstract_listener):
    n = Notifier.from_environment(abstract_listener.env)
    assert n.ready() is True
    assert abstract_listener.one() == b"READY=1"


# -- disabled and failing -----------------------------------------------------


def test_no_notify_socket_is_a_silent_no_op(monkeypatch):
    def no_socket(*args, **kwargs):
        raise AssertionError("a socket was created although NOTIFY_SOCKET is unset")

    monkeypatch.setattr(socket, "socket", no_socket)
    n = Notifier.from_environment({})
    assert not n.enabled
    assert n.ready() is False
    assert n.status("x") is False
    assert n.reloading() is False
    assert n.stopping() is False
    assert n.watchdog() is False
    assert n.send_errors == 0


def test_empty_notify_socket_counts_as_unset():
    assert not Notifier.from_environment({"NOTIFY_SOCKET": ""}).enabled


def test_relative_notify_socket_path_is_refused():
    # sd_notify(3) accepts only absolute paths and @abstract names.
    assert not Notifier.from_environment({"NOTIFY_SOCKET": "run/notify"}).enabled


def test_unset_environment_removes_notify_socket_from_environ(listener):
    environ = dict(listener.env, OTHER="kept")
    n = Notifier.from_environment(environ, unset_environment=True)
    assert environ == {"OTHER": "kept"}
    n.ready()
    assert listener.one() == b"READY=1"


def test_send_to_a_vanished_socket_never_raises_and_logs_once(listener, caplog):
    n = Notifier.from_environment(listener.env)
    listener.close()
    os.unlink(listener.address)
    with caplog.at_level(logging.DEBUG, logger="dcdiag_daemon.notify"):
        assert n.ready() is False
        assert n.watchdog() is False
        assert n.status("still alive") is False
    assert n.send_errors == 3
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1


def test_send_to_an_unbound_abstract_name_never_raises():
    n = Notifier.from_environment({"NOTIFY_SOCKET": f"@dcdiag-nobody-{uuid.uuid4().hex}"})
    assert n.stopping() is False
    assert n.send_errors == 1


# -- watchdog pacer -------------------------------------------------------------


def pacer_for(listener, **env):
    environ = dict(listener.env, **env)
    return WatchdogPacer.from_environment(Notifier.from_environment(environ), environ)


def test_interval_is_half_of_watchdog_usec(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000")  # WatchdogSec=10s
    assert pacer.enabled
    assert pacer.timeout == pytest.approx(10.0)
    assert pacer.interval == pytest.approx(5.0)


def test_pings_at_half_the_interval_with_a_fake_clock(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000")
    sent_at = [t for t in range(0, 21) if pacer.maybe_ping(float(t), healthy=True)]
    # First healthy call pings at once, then every 5 s.
    assert sent_at == [0, 5, 10, 15, 20]
    assert listener.messages() == [b"WATCHDOG=1"] * 5


def test_pings_follow_the_clock_not_the_call_count(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="2000000")  # interval 1 s
    times = [0.0, 0.3, 0.999, 1.0, 1.5, 2.2, 2.4, 3.19, 3.2]
    sent_at = [t for t in times if pacer.maybe_ping(t, healthy=True)]
    # 0.0; next due 1.0; then 2.2 (>= 2.0); then 3.2 (>= 3.2).
    assert sent_at == [0.0, 1.0, 2.2, 3.2]
    assert len(listener.messages()) == 4


def test_no_ping_while_unhealthy(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000")
    assert not any(pacer.maybe_ping(float(t), healthy=False) for t in range(0, 31))
    assert listener.messages() == []


def test_ping_resumes_as_soon_as_healthy_again(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000")
    health = {t: not (6 <= t < 14) for t in range(0, 20)}
    sent_at = [t for t in range(0, 20) if pacer.maybe_ping(float(t), health[t])]
    # 0 and 5 while healthy; nothing 6..13; 14 is overdue (>= 5 + 5): at once;
    # then 19.
    assert sent_at == [0, 5, 14, 19]
    assert len(listener.messages()) == 4


def test_watchdog_pid_of_another_process_disables_the_pacer(listener):
    other = os.getpid() + 1
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000", WATCHDOG_PID=str(other))
    assert not pacer.enabled
    assert pacer.interval is None
    assert not any(pacer.maybe_ping(float(t), healthy=True) for t in range(0, 21))
    assert listener.messages() == []


def test_watchdog_pid_equal_to_ours_keeps_it_enabled(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000", WATCHDOG_PID=str(os.getpid()))
    assert pacer.enabled
    assert pacer.maybe_ping(0.0, healthy=True)
    assert listener.one() == b"WATCHDOG=1"


def test_explicit_pid_argument_is_compared_with_watchdog_pid(listener):
    environ = dict(listener.env, WATCHDOG_USEC="10000000", WATCHDOG_PID="4242")
    n = Notifier.from_environment(environ)
    assert WatchdogPacer.from_environment(n, environ, pid=4242).enabled
    assert not WatchdogPacer.from_environment(n, environ, pid=4243).enabled


@pytest.mark.parametrize("value", [None, "", "0", "-5", "ten", "1.5"])
def test_missing_or_invalid_watchdog_usec_disables_the_pacer(listener, value):
    extra = {} if value is None else {"WATCHDOG_USEC": value}
    pacer = pacer_for(listener, **extra)
    assert not pacer.enabled
    assert pacer.interval is None and pacer.timeout is None
    assert pacer.maybe_ping(0.0, healthy=True) is False
    assert listener.messages() == []


def test_watchdog_without_notify_socket_is_disabled():
    environ = {"WATCHDOG_USEC": "10000000"}
    pacer = WatchdogPacer.from_environment(Notifier.from_environment(environ), environ)
    assert not pacer.enabled
    assert pacer.maybe_ping(0.0, healthy=True) is False


def test_pacer_survives_the_socket_vanishing(listener):
    pacer = pacer_for(listener, WATCHDOG_USEC="10000000")
    assert pacer.maybe_ping(0.0, healthy=True) is True
    listener.close()
    os.unlink(listener.address)
    # Due again at 5 s: the send fails, nothing raises, one attempt per interval.
    results = [pacer.maybe_ping(float(t), healthy=True) for t in range(1, 11)]
    assert results == [False] * 10
    assert pacer.pings == 3  # at 0, 5 and 10
