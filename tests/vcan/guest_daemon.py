"""Runs INSIDE the vcan VM, called by test_daemon_socketcan.py: the daemon against can-utils.

Usage: PYTHON guest_daemon.py OUT_DIR      (OUT_DIR/config.json written by the host)

Standard library only (no python-can in this process: its import alone costs
~2.5 s under TCG).  ``dcdiag-daemon`` runs as a separate process, started as
a user would start it (the venv's real binary, ``--bus vcan0 --no-tui
--state-dir ...``), plus ``--status-socket`` so this script can follow the
daemon's own counters (one JSON snapshot about every 0.25 s, as
``dcdiag-daemon monitor`` does).  can-utils do the talking: ``canplayer``
plays the logs the host simulated, ``cansend``/``cangen`` send odd frames,
``candump -L any,0FE:7FF`` records every alarm frame of the whole run (bound
to *any*, so it outlives ``ip link delete vcan0``).

Every phase records what it did and saw with wall-clock marks (the clock of
candump's and the daemon's timestamps); one JSON report goes to
``OUT_DIR/report.json`` and the host asserts on it.  A phase that raises is
recorded and the next phases still run.

Under TCG the guest runs 20-30x slower than the host and shares two host
cores with whatever else runs there: the daemon judges ~1,500 frames/s, and
canplayer, playing a 3 kHz log in real time, stalls for 20-300 ms now and
then.  A stall breaks the step continuity the judging needs (a gap of more
than 1.5 steps resets the detectors, and a clear needs 200 good steps in a
row), so the drive logs are played as a burst (``canplayer -t -g 0``): the
frames' kernel timestamps stay microseconds apart (continuous, mostly), and
the daemon works off the backlog from its socket queue, judging on the
frames' own timestamps.  For that the socket queues must hold a whole log
(``net.core.rmem_default`` 32 MiB in the VM; the default 208 KiB holds ~280
frames), and so must the per-CPU backlog vcan's loopback goes through
(``net.core.netdev_max_backlog``, default 1000).  The logs are read from the
guest's tmpfs and captures written there first: 9p traffic while a burst
plays stalls it; and the daemons and the capturing candump are stopped
(SIGSTOP) while a burst plays, so that one vCPU is busy, not two (``paused``:
the frames wait in their socket queues, stamped when sent).  A busy host
still stalls a burst now and then, so every play is captured (``candump -L
vcan0``) for the host to judge the same frames, and after a jam the healthy
log is played until the fault has cleared (``settle``).  Only the storm log
is played in real time: it is made of gaps.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback

OUT = sys.argv[1]
with open(os.path.join(OUT, "config.json")) as _f:
    CFG = json.load(_f)
CHANNEL = "vcan0"
DAEMON = CFG["daemon"]
PROFILES = CFG["profiles"]  # x-axis, and w-axis (node 2) whose frames only the storm carries
LOGS = CFG["logs"]  # name -> {"path": ..., "frames": N}
RMEM = 32 << 20
MARKER_ID = 0x7FE  # candump readiness; no profile names it
SCRATCH = "/tmp/dcdiag-guest"  # the guest's own tmpfs
os.makedirs(SCRATCH, exist_ok=True)
LOCAL_LOGS = {}
for _name, _log in LOGS.items():  # read over 9p once, here, not by canplayer while it plays
    LOCAL_LOGS[_name] = shutil.copy(_log["path"], os.path.join(SCRATCH, os.path.basename(_log["path"])))
T0 = time.time()
REPORT: dict = {"phases": {}, "errors": {}, "marks": {}, "daemons": {}, "config": CFG}


def now() -> float:
    return time.time()


def sh(*args: str, timeout: float = 60) -> dict:
    t = now()
    p = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    return {"cmd": " ".join(args), "rc": p.returncode, "stdout": p.stdout, "stderr": p.stderr,
            "t": t, "seconds": round(now() - t, 3)}


def wait_for(pred, timeout: float, interval: float = 0.05):
    end = time.monotonic() + timeout
    while True:
        got = pred()
        if got or time.monotonic() >= end:
            return got
        time.sleep(interval)


def read(path: str) -> str:
    with open(path) as f:
        return f.read().strip()


# -- the daemon as a separate process ------------------------------------------


class Daemon:
    """One ``dcdiag-daemon`` process: its stderr lines (timestamped here) and its snapshots."""

    def __init__(self, name: str, profiles: list[str], *extra: str):
        self.name = name
        self.sock_path = f"/tmp/dcdiag-{name}.sock"
        self.state_dir = f"/tmp/dcdiag-{name}-state"
        self.lines: list[tuple[float, str]] = []
        self.snaps: list[dict] = []  # compact, one per snapshot
        self.last: dict | None = None  # the latest full snapshot
        self.exit_code: int | None = None
        self.args = [DAEMON, "--bus", CHANNEL, "--profiles", *profiles, "--no-tui",
                     "--state-dir", self.state_dir, "--status-socket", self.sock_path,
                     "--duration", str(CFG["max_daemon_seconds"]), *extra]
        self._stdout = open(os.path.join(OUT, f"{name}.stdout"), "w")
        self.started = now()
        self.proc = subprocess.Popen(self.args, stdout=self._stdout, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, text=True, bufsize=1)
        self._lock = threading.Lock()
        threading.Thread(target=self._read_stderr, daemon=True).start()
        threading.Thread(target=self._follow, daemon=True).start()

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            with self._lock:
                self.lines.append((now(), line.rstrip("\n")))

    def _follow(self) -> None:
        while self.proc.poll() is None:
            try:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.connect(self.sock_path)
                break
            except OSError:
                s.close()
                time.sleep(0.1)
        else:
            return
        buf = b""
        with s:
            while True:
                try:
                    data = s.recv(1 << 16)
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    snap = json.loads(line)
                    drive = snap["drives"][0]
                    compact = {"t": now(), "time": snap["time"], "bus_state": snap["bus_state"],
                               "frames": snap["frames"], "alarms": snap["alarms"],
                               "error_frames": snap["error_frames"], "errors": snap["errors"],
                               "judged": drive["steps_judged"], "active": drive["active"],
                               "state": drive["state"], "malformed": drive["malformed"],
                               "not_evaluated": drive["not_evaluated"]}
                    with self._lock:
                        self.last = snap
                        self.snaps.append(compact)

    # queries

    def snap(self) -> dict | None:
        with self._lock:
            return self.snaps[-1] if self.snaps else None

    def fresh_snap(self, after: float, timeout: float = 10) -> dict | None:
        """The first snapshot taken after ``after`` (wall clock, the daemon's own)."""
        return wait_for(lambda: (s := self.snap()) is not None and s["time"] > after and s, timeout)

    def line_index(self) -> int:
        with self._lock:
            return len(self.lines)

    def wait_line(self, pattern: str, since: int, timeout: float) -> tuple[float, str] | None:
        rx = re.compile(pattern)

        def find():
            with self._lock:
                for t, text in self.lines[since:]:
                    if rx.search(text):
                        return (t, text)
            return None

        return wait_for(find, timeout)

    def received(self) -> int:
        s = self.snap()
        return s["frames"]["received"] if s else -1

    def wait_received(self, target: int, timeout: float) -> dict:
        """Until the daemon has taken ``target`` frames, or stops taking any."""
        t = now()
        last, last_change = self.received(), time.monotonic()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = self.received()
            if got >= target:
                break
            if got != last:
                last, last_change = got, time.monotonic()
            elif time.monotonic() - last_change > 8 and self.proc.poll() is None:
                break  # nothing for 8 s: frames were lost
            time.sleep(0.1)
        return {"target": target, "received": self.received(), "seconds": round(now() - t, 2)}

    def stop(self, timeout: float = 60) -> dict:
        t = now()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.exit_code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.exit_code = self.proc.wait(10)
        self._stdout.close()
        return {"exit_code": self.exit_code, "stop_seconds": round(now() - t, 2), "stopped_at": t}

    def dump(self) -> dict:
        with self._lock:
            history = None
            path = os.path.join(self.state_dir, "history.jsonl")
            if os.path.exists(path):
                with open(path) as f:
                    history = f.read()
            with open(os.path.join(OUT, f"{self.name}.stdout")) as f:
                stdout = f.read()
            return {"args": self.args, "started": self.started, "exit_code": self.exit_code,
                    "lines": self.lines, "snaps": self.snaps, "last": self.last,
                    "stdout": stdout, "history": history}


def play(log: str, realtime: bool = False) -> dict:
    """canplayer, burst (-t -g 0) or at the log's timestamps; the log names vcan0."""
    args = ["canplayer", "-I", LOCAL_LOGS[log], f"{CHANNEL}={CHANNEL}"]
    if not realtime:
        args[1:1] = ["-t", "-g", "0"]
    res = sh(*args, timeout=120)
    res["end"] = now()
    res["log"] = log
    res["frames"] = LOGS[log]["frames"]
    return res


class Dump:
    """candump -L in the background, into the guest's tmpfs and then OUT (a 9p write per
    frame would stall the whole VM now and then)."""

    def __init__(self, name: str, *spec: str):
        self.path = os.path.join(OUT, name)
        self._tmp = os.path.join(SCRATCH, name)
        self._out = open(self._tmp, "w")
        self.proc = subprocess.Popen(["candump", "-L", *spec], stdout=self._out,
                                     stderr=subprocess.PIPE, text=True)
        if "," in spec[0]:  # filtered: it would not see the marker; binding takes far less
            time.sleep(0.5)
            return
        # ready once it has recorded a marker (an id the daemons' kernel filters keep out)
        def ready() -> bool:
            sh("cansend", CHANNEL, f"{MARKER_ID:03X}#")
            with open(self._tmp) as f:
                return f"{MARKER_ID:03X}#" in f.read()

        wait_for(ready, 20, 0.1)

    def stop(self) -> dict:
        # candump may lag under load: wait until it has written all it will write
        size, since, end = -1, time.monotonic(), time.monotonic() + 15
        while time.monotonic() < end:
            now_size = os.path.getsize(self._tmp)
            if now_size != size:
                size, since = now_size, time.monotonic()
            elif time.monotonic() - since > 0.5:
                break
            time.sleep(0.05)
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self._out.close()
        shutil.copyfile(self._tmp, self.path)
        return {"path": self.path, "rc": self.proc.returncode, "stderr": self.proc.stderr.read()}


PHASES = []


def phase(fn):
    PHASES.append(fn)
    return fn


def run_phases() -> None:
    for fn in PHASES:
        name = fn.__name__
        REPORT["marks"][f"{name}:start"] = now()
        try:
            REPORT["phases"][name] = fn()
        except Exception:  # noqa: BLE001 -- every failure goes to the host
            REPORT["errors"][name] = traceback.format_exc()
        REPORT["marks"][f"{name}:end"] = now()


D1: Daemon | None = None
D2: Daemon | None = None
ALARMS: Dump | None = None
HEARTBEATS: Dump | None = None
DRIVE = r"x-axis \(node 1\)"


PLAYS: list[dict] = []  # every play of a drive log, in order: the host replays their captures


@contextlib.contextmanager
def paused(*procs: subprocess.Popen):
    """SIGSTOP the readers while a burst plays, SIGCONT after: the frames wait in their socket
    queues, timestamped as they were sent, and canplayer has the VM to itself -- with two busy
    vCPUs on a busy host, the host preempts them more often, and each time the burst stalls."""
    live = [p for p in procs if p.poll() is None]
    for p in live:
        p.send_signal(signal.SIGSTOP)
    try:
        yield
    finally:
        for p in live:
            p.send_signal(signal.SIGCONT)


def judge_log(d: Daemon, log: str, tag: str) -> dict:
    """Play a drive log (burst) and wait until the daemon has judged all of it.

    ``candump -L vcan0`` records what was on the bus meanwhile (``TAG.bus.log``):
    the host replays it, the frames with the kernel timestamps the daemon saw.
    All RAISE and CLEAR lines of the log are out once the daemon has taken its
    last frame (it judges each frame as it takes it) and the drive's "no data"
    has come after it, 50 ms after the end of the log on the daemon's clock.
    """
    dump = Dump(f"{tag}.bus.log", CHANNEL)
    i = d.line_index()
    before = d.fresh_snap(now())
    with paused(dump.proc, *(x.proc for x in (D1, D2) if x is not None)):
        played = play(log)
    res = {"tag": tag, "log": log, "daemon": d.name, "before": before, "first_line": i, "play": played}
    res["taken"] = d.wait_received(before["frames"]["received"] + LOGS[log]["frames"], 120)
    res["silent"] = d.wait_line(rf"RAISE {DRIVE} no_data", i, 15)
    res["after"] = d.fresh_snap(now())
    res["last_line"] = d.line_index()
    res["dump"] = dump.stop()
    PLAYS.append(res)
    return res


def settle(d: Daemon, tag: str) -> list[dict]:
    """Play the healthy log until no judged fault is active (five times at most).

    A clear takes evidence from the plan's conditions the fault showed in
    (core.decision): the faulty log, whose jam is released in the ramp to
    the rapid return, does not bring its feed again, where the jam held the
    shaft.  A healthy drive brings it, and the phases after start clean.
    """
    plays = []
    for n in range(5):
        # the jam's cause (load) clears only on evidence from motion that the load is gone, which these
        # short logs do not give: it stays raised from the first jam on, and only the judged faults count here
        active = [k for k in d.snap()["active"] if k not in ("no_data", "load")]
        if not active:
            break
        plays.append(judge_log(d, "healthy", f"{tag}-settle{n + 1}"))
    return plays


# -- the phases ----------------------------------------------------------------


@phase
def start():
    global D1, ALARMS, HEARTBEATS
    # socket queues for a whole log; a per-CPU backlog of them too (vcan hands each frame to
    # netif_rx, whose queue holds netdev_max_backlog = 1000 before it drops)
    out = {"sysctl": sh("sysctl", "-w", f"net.core.rmem_default={RMEM}", f"net.core.rmem_max={RMEM}",
                        "net.core.netdev_max_backlog=100000"),
           "link": sh("ip", "-details", "link", "show", CHANNEL),
           "qdisc": sh("tc", "qdisc", "show", "dev", CHANNEL)["stdout"].strip()}
    ALARMS = Dump("alarms.log", "any,0FE:7FF")
    HEARTBEATS = Dump("heartbeats.log", "any,77E:7FF")  # the daemon's CiA 301 heartbeat (node 0x7E)
    D1 = Daemon("d1", PROFILES)
    opened = D1.wait_line(r"BUS vcan0 \(socketcan\) open; judging 2 drives", 0, 150)
    out["opened"] = opened
    out["startup_seconds"] = round(opened[0] - D1.started, 2) if opened else None
    out["first_snap"] = D1.fresh_snap(opened[0] if opened else now(), 20)
    return out


@phase
def healthy():
    return judge_log(D1, "healthy", "healthy")


@phase
def faulty():
    return {"judged": judge_log(D1, "faulty", "faulty"), "settle": settle(D1, "faulty")}


# (frame, reaches the daemon's socket) -- its kernel filters pass 0x080, 0x181, 0x281
# (11-bit), any RTR bit, and error frames (python-can's default error mask)
ODD_FRAMES = [
    ("181#0011", True),                     # TPDO1 of 2 bytes instead of 8: malformed
    ("281#00112233", True),                 # TPDO2 of 4 bytes: malformed
    ("181#R", True),                        # remote frame of a known id
    ("281#R", True),
    ("20000040#0000000000000000", True),    # error frame: bus-off
    ("123#DEADBEEF", False),                # ids no profile names
    ("7FF#00", False),
    ("00000181#0011223344556677", False),   # 29-bit 0x181 is not 11-bit 0x181
    ("181##01122334455667788", False),      # CAN FD: the daemon's socket is not FD-enabled
]


@phase
def odd_frames():
    d = D1
    i = d.line_index()
    before = d.fresh_snap(now())
    sends = [sh("cansend", CHANNEL, f) for f, _ in ODD_FRAMES]
    reaching = sum(1 for _, r in ODD_FRAMES if r)
    taken = d.wait_received(before["frames"]["received"] + reaching, 20)
    sent_at = now()
    after = d.fresh_snap(sent_at + 0.5)
    # a periodic summary line (every 5 s) that was made after the frames
    summary = d.wait_line(r"^<6>bus vcan0 .* malformed", i, 12)
    return {"before": before, "after": after, "taken": taken, "reaching": reaching,
            "sends": [{k: s[k] for k in ("cmd", "rc", "stderr")} for s in sends],
            "summary": summary, "alive": d.proc.poll() is None}


@phase
def link_down_up():
    d = D1
    i = d.line_index()
    out = {"down": sh("ip", "link", "set", CHANNEL, "down")}
    out["down_line"] = d.wait_line(r"BUS vcan0 \(socketcan\) down", i, 15)
    out["snap_down"] = d.fresh_snap(now())
    time.sleep(1.0)
    j = d.line_index()
    out["up"] = sh("ip", "link", "set", CHANNEL, "up")
    out["up_line"] = d.wait_line(r"BUS vcan0 \(socketcan\) up", j, 15)
    out["snap_up"] = d.fresh_snap(now())
    out["judged"] = judge_log(d, "short", "after-up")
    out["settle"] = settle(d, "after-up")
    return out


@phase
def link_delete():
    d = D1
    i = d.line_index()
    out = {"snap_before": d.fresh_snap(now())}
    out["delete"] = sh("ip", "link", "delete", CHANNEL)
    out["lost_line"] = d.wait_line(r"BUS vcan0 \(socketcan\) lost: .*re-opening", i, 15)
    out["cannot_open_line"] = d.wait_line(r"BUS vcan0 \(socketcan\): cannot open", i, 15)
    out["snap_gone"] = d.fresh_snap(now())
    # gone for longer than the alarm repeat (5 s): the active "no data" of both drives falls
    # due while there is no bus to send it on
    time.sleep(max(0.0, out["delete"]["t"] + 6.0 - now()))
    out["snap_gone_end"] = d.fresh_snap(now())
    j = d.line_index()
    out["readd"] = sh("sh", "-c", f"ip link add dev {CHANNEL} type vcan && ip link set up {CHANNEL}")
    out["up_line"] = d.wait_line(r"BUS vcan0 \(socketcan\) up", j, 15)
    out["snap_up"] = d.fresh_snap(now())
    out["judged"] = judge_log(d, "short", "after-readd")
    out["settle"] = settle(d, "after-readd")
    return out


@phase
def kernel_filters():
    global D2
    # the listen-only daemon starts now: its slow start overlaps this phase and the storm
    D2 = Daemon("d2", PROFILES[:1], "--listen-only")
    d = D1
    dump = Dump("filters.log", CHANNEL)
    before = d.fresh_snap(now())
    floods = [sh("cangen", CHANNEL, "-I", "123", "-L", "8", "-D", "i", "-g", "0", "-n", "1000"),
              sh("cangen", CHANNEL, "-e", "-I", "181", "-L", "8", "-g", "0", "-n", "300"),
              sh("cangen", CHANNEL, "-f", "-I", "281", "-L", "8", "-g", "0", "-n", "100"),
              sh("cangen", CHANNEL, "-I", "7FF", "-L", "1", "-g", "0", "-n", "100")]
    flooded = now()
    after = d.fresh_snap(flooded + 1.0)
    # positive control: a remote SYNC passes the filters and is counted as unknown
    control = sh("cansend", CHANNEL, "080#R")
    taken = d.wait_received(after["frames"]["received"] + 1, 15)
    control_after = d.fresh_snap(now())
    return {"before": before, "after": after, "control_after": control_after, "taken": taken,
            "floods": [{k: s[k] for k in ("cmd", "rc", "stderr", "seconds")} for s in floods],
            "control": control["rc"], "dump": dump.stop()}


@phase
def alarm_storm():
    d = D1
    out = {"txqueuelen": sh("ip", "link", "set", CHANNEL, "txqueuelen", "1"),
           "tx_queue_len": read(f"/sys/class/net/{CHANNEL}/tx_queue_len"),
           "qdisc": sh("tc", "qdisc", "show", "dev", CHANNEL)["stdout"].strip()}
    i = d.line_index()
    out["before"] = d.fresh_snap(now())
    out["play"] = play("storm", realtime=True)
    out["taken"] = d.wait_received(out["before"]["frames"]["received"] + LOGS["storm"]["frames"], 30)

    # wait for the rate bound's backlog to drain: the alarm count stands still for 2 s
    def drained():
        s = d.snap()
        key = (s["alarms"]["sent"], s["alarms"]["dropped_queue_full"])
        if key != drained.key:
            drained.key, drained.since = key, time.monotonic()
        return time.monotonic() - drained.since > 2.0

    drained.key, drained.since = None, time.monotonic()
    wait_for(drained, 30, 0.1)
    out["after"] = d.snap()
    out["lines"] = d.lines[i:]
    return out


@phase
def listen_only():
    out = {"d1_stop": D1.stop()}
    out["d2_opened"] = D2.wait_line(r"BUS vcan0 \(socketcan\) open; judging 1 drives", 0, 150)
    out["d2_startup_seconds"] = round(out["d2_opened"][0] - D2.started, 2) if out["d2_opened"] else None
    out["judged"] = judge_log(D2, "short", "listen-only")
    out["d2_stop"] = D2.stop()
    return out


if __name__ == "__main__":
    try:
        run_phases()
    finally:
        for d in (D1, D2):
            if d is not None:
                if d.proc.poll() is None:
                    d.stop()
                REPORT["daemons"][d.name] = d.dump()
        if ALARMS is not None:
            REPORT["alarms_dump"] = ALARMS.stop()
        if HEARTBEATS is not None:
            REPORT["heartbeats_dump"] = HEARTBEATS.stop()
        REPORT["plays"] = PLAYS
        REPORT["total_seconds"] = round(now() - T0, 2)
        with open(os.path.join(OUT, "report.json"), "w") as f:
            json.dump(REPORT, f)
        print(f"GUEST-DAEMON-DONE {REPORT['total_seconds']} s, errors in: {sorted(REPORT['errors'])}",
              flush=True)
