"""Runs INSIDE the vcan VM (or on a host with vcan0), called by test_vm_smoke.py.

Usage: PYTHON guest_smoke.py OUT_DIR

Every check is a step; each step's findings (or its exception) go into one
JSON document printed on the last line of stdout after ``SMOKE-RESULT ``, and
the host-side tests assert on it -- so a single VM boot serves all of them.
Under TCG code runs 20-30x slower than on the host: waits are generous, and
waits that expect *nothing* are short.

Steps that take vcan0 down or delete it run only when
``DCDIAG_SMOKE_DISPOSABLE=1`` (inside the throwaway VM, never on a host's own
vcan0).  The script exits with ``$DCDIAG_SMOKE_EXIT`` (default 0) so the host
can check that exit codes come back.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import traceback

T0 = time.monotonic()
RESULTS: dict = {"steps": {}, "errors": {}}
CHANNEL = "vcan0"
DISPOSABLE = os.environ.get("DCDIAG_SMOKE_DISPOSABLE") == "1"


def now() -> float:
    return round(time.monotonic() - T0, 3)


def step(fn):
    name = fn.__name__
    try:
        RESULTS["steps"][name] = fn()
    except Exception:  # noqa: BLE001 -- report every failure to the host
        RESULTS["errors"][name] = traceback.format_exc()
    RESULTS.setdefault("timeline", []).append((name, now()))
    return fn


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=60)


def exc_info(e: BaseException) -> dict:
    cause = e.__cause__ if isinstance(e.__cause__, OSError) else None
    return {"type": type(e).__name__,
            "error_code": getattr(e, "error_code", None),
            "errno": getattr(e, "errno", None) or (cause.errno if cause else None),
            "message": str(e)}


def wait_for(pred, timeout: float, interval: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(interval)
    return pred()


OUT = sys.argv[1] if len(sys.argv) > 1 else "/tmp"


@step
def environment():
    written = os.path.join(OUT, "guest-was-here")
    with open(written, "w") as f:
        f.write("hello from the guest\n")
    return {"cwd": os.getcwd(), "token": os.environ.get("DCDIAG_SMOKE_TOKEN"),
            "executable": sys.executable, "uid": os.getuid(),
            "uname": os.uname().release, "wrote": written,
            "af_can": hasattr(socket, "AF_CAN")}


@step
def link():
    base = f"/sys/class/net/{CHANNEL}/"
    read = lambda n: open(base + n).read().strip()  # noqa: E731
    return {"exists": os.path.isdir(base), "mtu": int(read("mtu")),
            "tx_queue_len": int(read("tx_queue_len")), "operstate": read("operstate"),
            "type": int(read("type")),      # 280 = ARPHRD_CAN
            "ip_details": sh("ip", "-details", "link", "show", CHANNEL).stdout,
            "qdisc": sh("tc", "qdisc", "show", "dev", CHANNEL).stdout.strip()}


@step
def can_utils():
    """candump -L in the background; cansend, canplayer and a CAN FD cansend."""
    log = os.path.join(OUT, "candump.log")
    player = os.path.join(OUT, "player.log")
    with open(player, "w") as f:
        f.write("(0.000000) vcan0 321#CAFE\n(0.010000) vcan0 1ABCDEF0#0102\n")
    with open(log, "w") as out:
        dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=out, stderr=subprocess.PIPE)
    markers = 0
    try:
        # candump flushes each line; send a marker until it shows up (= ready)
        def ready() -> bool:
            nonlocal markers
            markers += 1
            sh("cansend", CHANNEL, "7FF#00")
            return "7FF#00" in open(log).read()

        ok = wait_for(ready, 20, 0.1)
        sends = [sh("cansend", CHANNEL, "123#DEADBEEF"),
                 sh("canplayer", "-I", player),
                 sh("cansend", CHANNEL, "456##1" + "11" * 12)]      # FD, BRS flag, 12 bytes
        wait_for(lambda: "456##" in open(log).read(), 10)
    finally:
        dump.terminate()
        dump.wait(10)
    return {"ready": ok, "markers": markers, "log": open(log).read(),
            "send_rcs": [s.returncode for s in sends],
            "send_stderr": [s.stderr for s in sends]}


# python-can ------------------------------------------------------------------

t_import = time.monotonic()
import can  # noqa: E402

RESULTS["import_can_seconds"] = round(time.monotonic() - t_import, 2)
RESULTS["python_can"] = can.__version__


def msg(arb: int, data: bytes = b"", ext: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=ext)


def drain(bus: can.BusABC, timeout: float = 0.3) -> list[can.Message]:
    got = []
    while (m := bus.recv(timeout)) is not None:
        got.append(m)
    return got


def desc(m: can.Message | None):
    if m is None:
        return None
    return {"id": m.arbitration_id, "ext": m.is_extended_id, "data": m.data.hex(),
            "is_rx": m.is_rx, "fd": m.is_fd, "channel": m.channel}


FILTERS = [{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]
rx = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=FILTERS)
tx = can.Bus(interface="socketcan", channel=CHANNEL)


@step
def filters():
    """rx has a kernel filter 0x123/0x7FF (11-bit only); tx has none."""
    for m in (msg(0x100, b"\x01"), msg(0x123, b"\x02", ext=True), msg(0x123, b"\x03"),
              msg(0x523, b"\x04")):
        tx.send(m)
    first = rx.recv(5)
    return {"first": desc(first), "rest": [desc(m) for m in drain(rx)],
            "tx_sees_own": [desc(m) for m in drain(tx)], "state": str(rx.state)}


@step
def rx_buffer():
    """A burst into a receiver that does not read meanwhile: no send error on
    vcan (noqueue qdisc); the receiver's SO_RCVBUF bounds what it keeps."""
    n = 2000
    default_rcvbuf = rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    for i in range(n):
        tx.send(msg(0x123, i.to_bytes(2, "little")))
    kept_default = len(drain(rx))
    drain(tx, 0.05)
    big = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=FILTERS)
    # SO_RCVBUF is capped by net.core.rmem_max; SO_RCVBUFFORCE (needs
    # CAP_NET_ADMIN) is not
    big.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    capped_rcvbuf = big.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    forced = None
    if os.geteuid() == 0:
        big.socket.setsockopt(socket.SOL_SOCKET, 33, 4 << 20)   # SO_RCVBUFFORCE
        forced = big.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    for i in range(n):
        tx.send(msg(0x123, i.to_bytes(2, "little")))
    kept_big = len(drain(big))
    drain(rx, 0.05)
    big.shutdown()
    return {"sent": n, "default_rcvbuf": default_rcvbuf, "kept_default": kept_default,
            "rmem_max": int(open("/proc/sys/net/core/rmem_max").read()),
            "rcvbuf_asked_4MiB": capped_rcvbuf, "rcvbuf_forced_4MiB": forced,
            "kept_raised": kept_big}


@step
def txqueuelen():
    """vcan: noqueue qdisc, so txqueuelen does not matter; no ENOBUFS."""
    before = open(f"/sys/class/net/{CHANNEL}/tx_queue_len").read().strip()
    if DISPOSABLE:
        sh("ip", "link", "set", CHANNEL, "txqueuelen", "10")
    errors = []
    for i in range(1000):
        try:
            tx.send(msg(0x124, b""))
        except can.CanError as e:
            errors.append(exc_info(e))
            break
    drain(rx, 0.05)
    return {"before": before, "after": open(f"/sys/class/net/{CHANNEL}/tx_queue_len").read().strip(),
            "sent": 1000, "errors": errors,
            "qdisc": sh("tc", "qdisc", "show", "dev", CHANNEL).stdout.strip()}


def attempt(fn):
    try:
        return {"ok": desc(fn()) if fn is not None else None}
    except Exception as e:  # noqa: BLE001
        return {"raised": exc_info(e)}


@step
def link_down_up():
    """ip link set vcan0 down / up with open buses."""
    if not DISPOSABLE:
        return {"skipped": "not disposable"}
    out: dict = {}
    # a recv() blocked in another thread when the link goes down
    blocked: dict = {}

    def blocked_recv():
        t = time.monotonic()
        try:
            blocked["result"] = desc(rx.recv(20))
        except Exception as e:  # noqa: BLE001
            blocked["raised"] = exc_info(e)
        blocked["after_s"] = round(time.monotonic() - t, 2)

    th = threading.Thread(target=blocked_recv)
    th.start()
    time.sleep(1.0)
    t_down = time.monotonic()
    out["down_rc"] = sh("ip", "link", "set", CHANNEL, "down").returncode
    th.join(30)
    blocked["since_down_s"] = round(time.monotonic() - t_down, 2)
    out["blocked_recv"] = blocked
    out["operstate_down"] = open(f"/sys/class/net/{CHANNEL}/operstate").read().strip()
    out["recv_again_while_down"] = attempt(lambda: rx.recv(0.3))
    out["send_while_down"] = [attempt(lambda: tx.send(msg(0x123, b"\x05"))) for _ in range(2)]
    out["tx_recv_while_down"] = attempt(lambda: tx.recv(0.3))
    out["state_while_down"] = str(rx.state)
    out["up_rc"] = sh("ip", "link", "set", "up", CHANNEL).returncode
    out["send_after_up"] = attempt(lambda: tx.send(msg(0x123, b"\x06")))
    out["recv_after_up"] = attempt(lambda: rx.recv(5))
    return out


@step
def notifier_on_error():
    """A Notifier whose listener has on_error survives a link down/up.

    Also: a socket that has not yet reported the ENETDOWN of a link-down
    (here tx, which neither sent nor received while down) reports it on its
    next call -- even a send() after the link is up again.
    """
    if not DISPOSABLE:
        return {"skipped": "not disposable"}
    got, errors = [], []

    class L(can.Listener):
        def on_message_received(self, m):
            got.append(desc(m))

        def on_error(self, exc):
            errors.append(exc_info(exc))

    notifier = can.Notifier(rx, [L()], timeout=0.2)
    try:
        tx.send(msg(0x123, b"\x10"))
        wait_for(lambda: got, 5)
        sh("ip", "link", "set", CHANNEL, "down")
        wait_for(lambda: errors, 5)
        sh("ip", "link", "set", "up", CHANNEL)
        sends_after_up = [attempt(lambda: tx.send(msg(0x123, b"\x11"))) for _ in range(2)]
        wait_for(lambda: len(got) >= 2, 5)
        alive = all(t.is_alive() for t in notifier._readers if isinstance(t, threading.Thread))
    finally:
        notifier.stop()
    return {"received": got, "errors": errors, "thread_alive": alive,
            "sends_after_up": sends_after_up,
            "exception": repr(notifier.exception)}


@step
def link_delete():
    """ip link delete vcan0 with open buses; then vcan0 created again."""
    if not DISPOSABLE:
        return {"skipped": "not disposable"}
    out: dict = {"delete_rc": sh("ip", "link", "delete", CHANNEL).returncode}
    out["recv_after_delete"] = [attempt(lambda: rx.recv(0.3)) for _ in range(2)]
    out["send_after_delete"] = attempt(lambda: tx.send(msg(0x123, b"\x07")))
    try:
        can.Bus(interface="socketcan", channel=CHANNEL).shutdown()
        out["open_missing"] = {"ok": True}
    except Exception as e:  # noqa: BLE001
        out["open_missing"] = {"raised": exc_info(e)}
    out["readd_rc"] = sh("sh", "-c", f"ip link add dev {CHANNEL} type vcan && "
                         f"ip link set up {CHANNEL}").returncode
    out["old_send_after_readd"] = attempt(lambda: tx.send(msg(0x123, b"\x08")))
    sh("cansend", CHANNEL, "123#09")
    out["old_recv_after_readd"] = attempt(lambda: rx.recv(1.0))
    fresh = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=FILTERS)
    sh("cansend", CHANNEL, "123#0A")
    out["new_bus_recv"] = attempt(lambda: fresh.recv(5))
    fresh.shutdown()
    return out


rx.shutdown()
tx.shutdown()
RESULTS["total_seconds"] = now()
print("SMOKE-RESULT " + json.dumps(RESULTS), flush=True)
sys.exit(int(os.environ.get("DCDIAG_SMOKE_EXIT", "0")))
