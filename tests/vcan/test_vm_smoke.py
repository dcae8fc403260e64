"""Smoke tests of real SocketCAN (vcan0) in the qemu VM -- two VM boots in all.

Boot 1 runs ``guest_smoke.py`` with the test process's own interpreter
(``sys.executable``, a real path, not a pyenv shim) and all the checks below
assert on its JSON report.  Boot 2 checks the hard time-out.

What was observed (Debian 6.1.0-58-amd64 guest under TCG, python-can 4.6.1,
can-utils 2020.11 / 2023.03 of Debian 12) -- facts the daemon should be built on:

* vcan0 as created by ``ip link add dev vcan0 type vcan``: type 280
  (ARPHRD_CAN), **mtu 72** (CAN FD capable without any setting), qdisc
  **noqueue**, ``qlen`` 1000.  ``ip link set vcan0 txqueuelen 10`` changes the
  number but not the qdisc: bursts of 1000+ frames never raise ENOBUFS on
  vcan (the frame is looped back synchronously), unlike a real CAN device
  with a pfifo_fast queue of 10.
* A receiver that does not read meanwhile keeps only what fits in its
  SO_RCVBUF: default 212992 bytes -> ~278 classic frames of a 2000-frame
  burst (~766 bytes of buffer per frame); the rest is dropped silently (no
  error on either side).  ``setsockopt(SO_RCVBUF, 4 MiB)`` is capped at
  2 x net.core.rmem_max (425984 -> ~555 frames); SO_RCVBUFFORCE (root /
  CAP_NET_ADMIN) lifts the cap and then all 2000 arrive.
* Kernel filters: ``can_filters=[{"can_id": 0x123, "can_mask": 0x7FF,
  "extended": False}]`` passes the 11-bit 0x123 only -- not the 29-bit 0x123,
  not 0x100 or 0x523.  A bus does not receive its own frames
  (``receive_own_messages=False``), while another socket in the same process
  does.
* ``is_rx`` is **False** for every frame received on vcan0, even those sent
  by another socket or by ``cansend`` in another process (SocketCAN sets
  MSG_DONTROUTE for frames created on the local host): do not use ``is_rx``
  to tell our own frames from the bus's on vcan.
* ``bus.state`` is ``BusState.ACTIVE`` always, link down included (python-can's
  default; SocketCAN does not implement it).
* ``ip link set vcan0 down``: a ``recv()`` blocked in another thread raises
  at once (~0.1 s under TCG) ``CanOperationError`` with ``error_code`` 100
  (ENETDOWN, "Network is down").  The error is reported **once per socket**
  (the socket's pending error): the next ``recv()`` while still down just
  times out (returns None).  ``send()`` while down raises ENETDOWN every
  time.  A socket that had not reported it yet (neither sent nor received
  while down) raises the stale ENETDOWN on its **first call after the link is
  up again, even a send()**; the call after that works.  After
  ``ip link set up vcan0`` the same bus objects send and receive again (the
  socket stays bound).  A ``Notifier`` whose listener implements ``on_error``
  gets the ENETDOWN there, its thread keeps running and delivers frames
  after the link is back.
* ``ip link delete vcan0``: ``recv()`` raises ``CanOperationError`` error_code
  19 (ENODEV) once, then returns None forever; ``send()`` raises error_code 6
  (ENXIO, "No such device or address").  After vcan0 is created again the
  old bus stays dead (send ENXIO, receives nothing): the bus must be
  re-created, and a new one works.  Opening a bus on a missing interface
  raises a plain ``OSError`` errno 19 -- not a ``can.CanError``.
* candump -L prints FD frames as ``ID##F`` + data with F including the FDF
  flag (``cansend 456##1...`` -> ``456##5...``).
* Under TCG ``import can`` takes ~2-3 s; the whole boot 1 ~12-15 s.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time

import pytest

pytestmark = pytest.mark.vcan

HERE = os.path.dirname(os.path.abspath(__file__))
CANDUMP_L = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})(#|##)([0-9A-F]*)$")


def parse_candump_l(text: str) -> list[tuple[str, int, bool, str]]:
    """candump -L lines -> (interface, id, fd, data hex)."""
    frames = []
    for line in text.splitlines():
        m = CANDUMP_L.match(line.strip())
        assert m, f"not a candump -L line: {line!r}"
        _ts, iface, can_id, sep, data = m.groups()
        if sep == "##":
            data = data[1:]        # the flags nibble
        frames.append((iface, int(can_id, 16), sep == "##", data))
    return frames


@pytest.fixture(scope="module")
def smoke(vcan_runner, tmp_path_factory):
    out = tmp_path_factory.mktemp("vcan-smoke")
    env = dict(os.environ, DCDIAG_SMOKE_TOKEN="tok-42", DCDIAG_SMOKE_EXIT="42",
               DCDIAG_SMOKE_DISPOSABLE="1" if vcan_runner.disposable else "0")
    t0 = time.monotonic()
    res = vcan_runner.run([sys.executable, os.path.join(HERE, "guest_smoke.py"), str(out)],
                          cwd=str(out), timeout=240, env=env, writable=[str(out)])
    seconds = time.monotonic() - t0
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("SMOKE-RESULT ")]
    assert lines, f"no result; rc={res.returncode}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    report = json.loads(lines[-1][len("SMOKE-RESULT "):])
    report["_rc"], report["_out"], report["_seconds"] = res.returncode, str(out), seconds
    print(f"vcan smoke boot: {seconds:.1f} s, import can {report['import_can_seconds']} s")
    return report


def step(report, name):
    assert name not in report["errors"], report["errors"][name]
    return report["steps"][name]


def test_run_passes_cwd_env_exit_code_and_writable(smoke):
    env = step(smoke, "environment")
    assert smoke["_rc"] == 42
    assert env["cwd"] == smoke["_out"]
    assert env["token"] == "tok-42"
    assert env["executable"] == sys.executable
    assert env["af_can"]
    with open(os.path.join(smoke["_out"], "guest-was-here")) as f:
        assert f.read() == "hello from the guest\n"


def test_vcan0_exists_and_is_up(smoke):
    link = step(smoke, "link")
    assert link["exists"] and link["type"] == 280
    assert link["operstate"] in ("unknown", "up")
    assert "UP" in link["ip_details"] and "vcan" in link["ip_details"]
    assert link["mtu"] == 72            # CAN FD capable by default
    assert "noqueue" in link["qdisc"]


def test_candump_sees_cansend_and_canplayer(smoke):
    cu = step(smoke, "can_utils")
    assert cu["ready"] and cu["send_rcs"] == [0, 0, 0], cu
    frames = parse_candump_l(cu["log"])
    frames = [f for f in frames if f[1] != 0x7FF]       # readiness markers
    assert frames == [("vcan0", 0x123, False, "DEADBEEF"),
                      ("vcan0", 0x321, False, "CAFE"),
                      ("vcan0", 0x1ABCDEF0, False, "0102"),
                      ("vcan0", 0x456, True, "11" * 12)], cu["log"]


def test_python_can_kernel_filters(smoke):
    f = step(smoke, "filters")
    assert f["first"] == {"id": 0x123, "ext": False, "data": "03", "is_rx": False,
                          "fd": False, "channel": "vcan0"}
    assert f["rest"] == []              # 0x100, 29-bit 0x123, 0x523 filtered out
    assert f["tx_sees_own"] == []       # receive_own_messages=False
    assert f["state"] == "BusState.ACTIVE"


def test_receive_buffer_and_txqueuelen(smoke):
    rb = step(smoke, "rx_buffer")
    assert 0 < rb["kept_default"] < rb["sent"]          # silent drops past SO_RCVBUF
    if rb["rcvbuf_forced_4MiB"]:
        assert rb["kept_raised"] == rb["sent"]
    tq = step(smoke, "txqueuelen")
    assert tq["errors"] == []           # no ENOBUFS on vcan, whatever txqueuelen
    assert "noqueue" in tq["qdisc"]


def _raised(attempt, code):
    return "raised" in attempt and attempt["raised"]["error_code"] == code


def test_link_down_gives_enetdown_then_recovers(smoke, vcan_runner):
    if not vcan_runner.disposable:
        pytest.skip("would take the host's own vcan0 down")
    d = step(smoke, "link_down_up")
    assert d["down_rc"] == 0 and d["up_rc"] == 0
    blocked = d["blocked_recv"]
    assert blocked["raised"]["type"] == "CanOperationError", blocked
    assert blocked["raised"]["error_code"] == 100       # ENETDOWN
    assert blocked["since_down_s"] < 10
    assert d["operstate_down"] == "down"
    assert d["recv_again_while_down"] == {"ok": None}   # reported once per socket
    assert all(_raised(a, 100) for a in d["send_while_down"])
    assert d["send_after_up"] == {"ok": None}
    assert d["recv_after_up"]["ok"]["data"] == "06"     # same bus works again

    n = step(smoke, "notifier_on_error")
    assert [e["error_code"] for e in n["errors"]] == [100]
    assert n["thread_alive"]
    assert [m["data"] for m in n["received"]][:1] == ["10"]
    assert "11" in [m["data"] for m in n["received"]]
    sends = n["sends_after_up"]
    # the stale, not yet reported ENETDOWN comes out of the first send after up
    assert _raised(sends[0], 100) and sends[1] == {"ok": None}, sends


def test_link_delete_gives_enodev_and_needs_a_new_bus(smoke, vcan_runner):
    if not vcan_runner.disposable:
        pytest.skip("would delete the host's own vcan0")
    d = step(smoke, "link_delete")
    assert d["delete_rc"] == 0 and d["readd_rc"] == 0
    assert _raised(d["recv_after_delete"][0], 19)        # ENODEV, once
    assert d["recv_after_delete"][1] == {"ok": None}
    assert _raised(d["send_after_delete"], 6)            # ENXIO
    assert d["open_missing"]["raised"]["type"] == "OSError"
    assert d["open_missing"]["raised"]["errno"] == 19
    assert _raised(d["old_send_after_readd"], 6)
    assert d["old_recv_after_readd"] == {"ok": None}
    assert d["new_bus_recv"]["ok"]["data"] == "0a"


def test_hard_timeout_kills_the_vm(vcan_runner, vcan_vm):
    t0 = time.monotonic()
    with pytest.raises(vcan_vm.RunTimeout) as info:
        vcan_runner.run("echo started; sleep 600", timeout=15)
    elapsed = time.monotonic() - t0
    assert elapsed < 15 + 10
    assert "time-out after 15 s" in str(info.value)
    assert info.value.stdout == "started\n"
    if vcan_runner.disposable:
        assert "running the command" in info.value.console
        assert "console tail" in str(info.value)
