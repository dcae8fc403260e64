"""The daemon on a real SocketCAN vcan0, against can-utils (issue 5) -- one VM boot in all.

The host simulates the drive logs (fast, here) and boots the VM once; the
guest script ``guest_daemon.py`` runs ``dcdiag-daemon --bus vcan0 --profiles
... --no-tui --state-dir ...`` as a separate process -- the venv's real
binary, as a user would -- while can-utils play the logs (``canplayer``),
send odd frames (``cansend``, ``cangen``), take the link down, delete and
re-add it, and ``candump -L any,0FE:7FF`` records every alarm frame of the
run.  The guest follows the daemon's counters over its status socket
(``--status-socket``, what ``dcdiag-daemon monitor`` reads) and writes one
JSON report; every check is here, on the host.  Alarm frames are decoded with
cantools from the shipped DBC (``DcdiagAlarm`` at 0x0FE).

The profiles are a copy of the shipped ``drives/x-axis.yaml`` (taken when
the run starts, so an edit meanwhile cannot split the host from the guest)
and the same drive once more as ``w-axis``, node 2, whose frames only the
alarm storm carries.

How the logs are played, and why (details in ``guest_daemon.py``): under TCG
the daemon judges ~1,500 frames/s, half of what one x-axis drive sends (SYNC +
TPDO1 + TPDO2 at 1 kHz), and canplayer in real time stalls often enough to
break the step continuity the judging needs (a gap over 1.5 steps resets the
detectors).  So a drive log goes out as a burst (``canplayer -t -g 0``) into
socket queues made large enough (``net.core.rmem_default`` 32 MiB, in the VM
only) while the daemon is stopped (SIGSTOP, then SIGCONT), and the daemon
judges the backlog on the frames' kernel timestamps, as it would after any
scheduling delay.  Even a burst is stalled now and then when the host is
busy, so each play is
recorded by ``candump -L vcan0`` and the host feeds the captures, in order,
to the daemon's own pipeline (``replay``'s): the reference for what the live
daemon must have decided from the frames as they were on the bus.
canplayer takes python-can's ``.log`` lines, trailing `` R`` included: each
capture holds exactly the frames of its log, ids and data, in order.

"No data" comes with every log: the drive falls silent at its end, and 50 ms
later (the profile's frame timeout, on the daemon's clock) the daemon raises
``no_data`` and repeats it every 5 s until the next log starts -- alarm frames
with Fault 4 between the plays, which the checks expect.  The judging itself
(``unidentifiable`` and the other detectors) is compared with the reference,
``no_data`` is not: it follows the daemon's wall clock, not the frames.

Three tests were found failing by this suite and the daemon fixed: alarms
due while the bus is re-opened counted as dropped, python-can's log records
given a priority, and the alarm rate bound stamped after each send.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
SHIPPED = REPO / "drives"
DBC = SHIPPED / "dcdiag.dbc"  # the alarm frames are decoded with the shipped DBC
DAEMON = Path(sys.executable).parent / "dcdiag-daemon"
ALARM_ID = 0x0FE
HEARTBEAT_ID = 0x77E  # CiA 301: 0x700 + the daemon's node id 0x7E
DRIVE_IDS = {0x080, 0x181, 0x281}  # SYNC, TPDO1 and TPDO2 of node 1
MARKER_ID = 0x7FE  # guest_daemon's: a capture is ready once candump has recorded one
MAX_ALARM_RATE = 20  # the daemon's default --max-alarm-rate

CLEARED, UNIDENTIFIABLE, NO_DATA, BUS = 0, 1, 4, 5
CANDUMP_L = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})(#|##)(R|[0-9A-F]*)(?: [RT])?$")

# The drive logs: name -> simulate arguments; all x-axis, one drive, 1 ms steps.
LOGS = {
    "healthy": ["--duration", "2", "--seed", "11"],
    "faulty": ["--duration", "3", "--seed", "12", "--fault", "jam:5Nm@1s-2s"],
    "short": ["--duration", "2", "--seed", "13", "--fault", "jam:5Nm@0.3s-0.7s"],
}
STORM_PERIOD = 0.090  # s: 2 steps, then a silence past the 50 ms frame timeout: 2 transitions
STORM_STEPS = 2
STORM_SECONDS = 4.0
STORM_NODE = 2  # w-axis: the x-axis profile once more, whose frames only the storm carries


# -- logs --------------------------------------------------------------------


def parse_log(text: str) -> list[tuple[float, str, int, str]]:
    """candump -L / python-can .log lines -> (timestamp, interface, id, data); 'R' for a
    remote frame, '#' + flags + data for CAN FD."""
    frames = []
    for line in text.splitlines():
        if not line.strip():
            continue
        m = CANDUMP_L.match(line.strip())
        assert m, f"not a candump -L line: {line!r}"
        ts, iface, can_id, sep, data = m.groups()
        frames.append((float(ts), iface, int(can_id, 16), ("#" if sep == "##" else "") + data))
    return frames


def make_storm_log(healthy_log: Path, path: Path) -> int:
    """Bursts of STORM_STEPS steps of two moving drives (x-axis and w-axis), STORM_PERIOD apart:
    "no data" raised and cleared for each in every period, ~40 transitions/s against the alarm
    rate bound of 20/s."""
    steps: list[list[str]] = []
    for line in healthy_log.read_text().splitlines():
        rest = line.split(" ", 1)[1]
        iface, frame, *tail = rest.split(" ")
        if frame.startswith("080#"):
            steps.append([])
        steps[-1].append(rest)
        if not frame.startswith("080#"):  # the same TPDO from node 2
            other = f"{int(frame[:3], 16) - 1 + STORM_NODE:03X}{frame[3:]}"
            steps[-1].append(" ".join([iface, other, *tail]))
    lines, k, t = [], len(steps) // 4, 0.0
    while t < STORM_SECONDS:
        for j in range(STORM_STEPS):
            for n, rest in enumerate(steps[k % len(steps)]):
                lines.append(f"({t + j * 0.001 + n * 0.00002:.6f}) {rest}")
            k += 1
        t += STORM_PERIOD
    path.write_text("\n".join(lines) + "\n")
    return len(lines)


def simulate(profile: Path, out: Path, name: str, args: list[str]) -> int:
    path = out / f"{name}.log"
    subprocess.run([str(DAEMON), "simulate", str(profile), *args, "--output", str(path)],
                   check=True, capture_output=True, text=True, timeout=120)
    return sum(1 for _ in path.open())


class Reference:
    """The daemon's own pipeline (``replay``'s) fed with logs on their own clock.

    Fed with what candump recorded while a daemon judged, play after play,
    it must decide what that daemon decided: the frames and their kernel
    timestamps are the same.  Each play starts seconds after the one before,
    a gap that resets the detectors as it did live; an active fault carries
    over, as it did live.
    """

    def __init__(self, profiles: list[str]):
        from dcdiag_daemon.commands.replay import Replay
        from dcdiag_daemon.profiles import load_profiles

        self.replay = Replay(load_profiles(profiles), 0x7E)
        assert self.replay.profiles[0].name == "x-axis"

    def feed(self, path: Path) -> dict:
        import can

        r = self.replay
        judged = r.engine.drives()[0].steps_judged if r.engine else 0
        first = last = None
        for msg in can.LogReader(str(path)):
            r.feed(msg)
            first = msg.timestamp if first is None else first
            last = msg.timestamp
        events = []
        for f in r.faults[0]:
            if f["kind"] == "no_data":
                continue
            for action, t in (("RAISE", f["raised"]), ("CLEAR", f["cleared"])):
                if t is not None and first <= t <= last:
                    events.append((t, action, f["kind"]))
        return {"judged": r.engine.drives()[0].steps_judged - judged,
                "transitions": [(a, k) for _t, a, k in sorted(events)], "first": first, "last": last}


def replay_report(profile: Path, log: Path) -> dict:
    """``dcdiag-daemon replay --report`` of a log as simulated (what the logs are meant to be)."""
    report = log.with_suffix(".replay.json")
    subprocess.run([str(DAEMON), "replay", "--profiles", str(profile), "--report", str(report), "--",
                    str(log)], check=True, capture_output=True, text=True, timeout=120)
    return json.loads(report.read_text())


def expected_transitions(report: dict) -> list[tuple[str, str]]:
    """The raises and clears of a replay report, in order, without no_data."""
    events = []
    for f in report["drives"][0]["faults"]:
        if f["kind"] == "no_data":
            continue
        events.append((f["raised"], "RAISE", f["kind"]))
        if f.get("cleared") is not None:
            events.append((f["cleared"], "CLEAR", f["kind"]))
    return [(action, kind) for _t, action, kind in sorted(events)]


def decode_alarms(text: str, can_id: int = ALARM_ID, name: str = "DcdiagAlarm") -> list[dict]:
    """The frames of a candump -L capture of ``can_id`` alone, decoded by the shipped DBC's ``name``."""
    import cantools

    db = cantools.database.load_file(str(DBC))
    message = db.get_message_by_frame_id(can_id)
    assert message.name == name
    frames = []
    for ts, iface, frame_id, data in parse_log(text):
        assert frame_id == can_id and iface == "vcan0", (ts, iface, frame_id, data)
        frames.append({"t": ts, **message.decode(bytes.fromhex(data), decode_choices=False)})
    return frames


# -- the run ------------------------------------------------------------------


@pytest.fixture(scope="module")
def run(vcan_runner, tmp_path_factory):
    if not vcan_runner.disposable:
        pytest.skip("takes vcan0 down and deletes it: only in the throwaway VM")
    assert DAEMON.is_file(), DAEMON
    out = tmp_path_factory.mktemp("vcan-daemon")
    t0 = time.monotonic()
    # the shipped x-axis profile and DBC as they are now: others may edit them meanwhile
    drives = out / "drives"
    drives.mkdir()
    for name in ("x-axis.yaml", "dcdiag.dbc"):
        shutil.copy(SHIPPED / name, drives / name)
    profile = drives / "x-axis.yaml"
    text = profile.read_text()
    assert re.search(r"(?m)^name: x-axis$", text) and re.search(r"(?m)^node_id: 1$", text)
    (drives / "w-axis.yaml").write_text(re.sub(r"(?m)^node_id: 1$", f"node_id: {STORM_NODE}",
                                               re.sub(r"(?m)^name: x-axis$", "name: w-axis", text)))
    profiles = [str(profile), str(drives / "w-axis.yaml")]
    logs = {name: {"path": str(out / f"{name}.log"), "frames": simulate(profile, out, name, args)}
            for name, args in LOGS.items()}
    logs["storm"] = {"path": str(out / "storm.log"),
                     "frames": make_storm_log(out / "healthy.log", out / "storm.log")}
    simulated = {name: replay_report(profile, out / f"{name}.log") for name in LOGS}
    host_seconds = time.monotonic() - t0
    config = {"daemon": str(DAEMON), "profiles": profiles, "logs": logs, "max_daemon_seconds": 400}
    (out / "config.json").write_text(json.dumps(config))
    t0 = time.monotonic()
    res = vcan_runner.run([sys.executable, str(HERE / "guest_daemon.py"), str(out)],
                          cwd=str(out), timeout=360, writable=[str(out)])
    seconds = time.monotonic() - t0
    report_path = out / "report.json"
    assert report_path.exists(), f"no report; rc={res.returncode}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    report = json.loads(report_path.read_text())
    report["_out"], report["_seconds"], report["_simulated"] = out, seconds, simulated
    report["_alarms"] = decode_alarms((out / "alarms.log").read_text())
    report["_heartbeats"] = decode_alarms((out / "heartbeats.log").read_text(), HEARTBEAT_ID, "DcdiagHeartbeat")
    references, report["_references"] = {}, {}
    for play in report["plays"]:
        args = report["daemons"][play["daemon"]]["args"]
        ref = references.setdefault(play["daemon"], Reference(profiles if profiles[1] in args else profiles[:1]))
        report["_references"][play["tag"]] = ref.feed(Path(play["dump"]["path"]))
    print(f"\nvcan daemon run: host {host_seconds:.1f} s, VM {seconds:.1f} s (guest script "
          f"{report['total_seconds']} s, daemon start {report['phases'].get('start', {}).get('startup_seconds')} s, "
          f"listen-only daemon start {report['phases'].get('listen_only', {}).get('d2_startup_seconds')} s, "
          f"{len(report['plays'])} plays); files in {out}")
    return report


def phase(run, name):
    assert name not in run["errors"], run["errors"][name]
    return run["phases"][name]


def window(run, name):
    return run["marks"][f"{name}:start"], run["marks"][f"{name}:end"]


def alarms_between(run, lo, hi, drive=None):
    return [a for a in run["_alarms"] if lo <= a["t"] <= hi and drive in (None, a["DriveId"])]


def alarms_of(run, before, after, drive=None):
    """The alarm frames the daemon (d1) sent between two of its snapshots, by its own count:
    every frame is on the bus, in order (test_alarm_counter_has_no_gap)."""
    sent = run["_alarms"][before["alarms"]["sent"]:after["alarms"]["sent"]]
    return [a for a in sent if drive in (None, a["DriveId"])]


def lines_between(run, daemon, lo, hi):
    return [(t, text) for t, text in run["daemons"][daemon]["lines"] if lo <= t <= hi]


def lines_in(run, daemon, name):
    return [text for _t, text in lines_between(run, daemon, *window(run, name))]


def transitions(lines, *, no_data=False, drive="x-axis"):
    """RAISE/CLEAR lines of a drive -> [(action, fault)], no_data left out unless asked."""
    out = []
    for text in lines:
        m = re.match(rf"<\d>(RAISE|CLEAR) {drive} \(node \d+\) (\w+)", text)
        if m and (no_data or m.group(2) != "no_data"):
            out.append((m.group(1), m.group(2)))
    return out


def plays_of(run, name):
    lo, hi = window(run, name)
    return [p for p in run["plays"] if lo <= p["play"]["t"] <= hi]


def check_play(run, play) -> list[tuple[str, str]]:
    """What every play must show; returns the daemon's raises and clears (no_data aside)."""
    log = run["config"]["logs"][play["log"]]
    assert play["play"]["rc"] == 0, play["play"]
    # canplayer put every line of the log on the bus, id and data as written (trailing R and all)
    played = [(i, d) for _t, _f, i, d in parse_log(Path(log["path"]).read_text())]
    captured = parse_log(Path(play["dump"]["path"]).read_text())
    assert [(i, d) for _t, _f, i, d in captured if i in DRIVE_IDS] == played
    # the daemon took every one of them, and judged every step the reference judges
    before, after = play["before"], play["after"]
    assert after["frames"]["received"] - before["frames"]["received"] == log["frames"]
    assert after["frames"]["malformed"] == before["frames"]["malformed"]
    assert after["errors"] == 0
    reference = run["_references"][play["tag"]]
    assert after["judged"] - before["judged"] == reference["judged"]
    # and decided what the reference decides from the same frames
    lines = [t for _, t in run["daemons"][play["daemon"]]["lines"][play["first_line"]:play["last_line"]]]
    live = transitions(lines)
    assert live == reference["transitions"], (play["tag"], live, reference)
    assert play["silent"], f"no 'no data' after the end of the log: {lines}"
    return live


def faults(alarms):
    return [a["Fault"] for a in alarms]


def fault_numbers(names):
    """Fault names as the daemon's snapshot gives them -> the Fault values of the shipped DBC's table."""
    import cantools

    choices = cantools.database.load_file(str(DBC)).get_message_by_frame_id(ALARM_ID).get_signal_by_name("Fault").choices
    by_name = {str(label): value for value, label in choices.items()}
    return {by_name[name] for name in names}


# -- 1: a healthy and a faulty drive, played by canplayer ---------------------


def test_daemon_starts_as_a_user_would(run):
    start = phase(run, "start")
    d1 = run["daemons"]["d1"]
    assert d1["args"][:2] == [str(DAEMON), "--bus"] and "--no-tui" in d1["args"]
    assert start["opened"], d1["lines"]
    assert d1["lines"][0][1] == "<6>BUS vcan0 (socketcan) open; judging 2 drives"
    assert start["first_snap"]["bus_state"] == "up"


def test_the_heartbeat_is_on_the_bus_while_d1_runs_and_never_listen_only(run):
    """CiA 301: a boot-up (0) once d1 has opened vcan0, then operational (5) on its 1 s period, no
    boot-up again when the deleted link is re-opened (no restart), nothing from d2 (listen-only)."""
    beats = run["_heartbeats"]
    opened = phase(run, "start")["opened"]
    assert beats and beats[0]["NmtState"] == 0 and abs(beats[0]["t"] - opened[0]) < 2, (beats[:2], opened)
    assert {b["NmtState"] for b in beats[1:]} == {5}
    p = phase(run, "listen_only")
    d1_gone = p["d1_stop"]["stopped_at"] + p["d1_stop"]["stop_seconds"]
    times = [b["t"] for b in beats]
    assert [t for t in times if t > d1_gone] == []
    # on its schedule: never a burst (a stopped or starved loop starts afresh), mostly 1 s apart
    gaps = sorted(b - a for a, b in zip(times[1:], times[2:]))
    assert len(gaps) > 20 and gaps[0] > 0.5 and 0.9 < gaps[len(gaps) // 2] < 1.1, gaps


def test_the_logs_are_what_they_claim(run):
    """The simulated logs as replay judges them: the healthy one is healthy, the others jam."""
    sim = run["_simulated"]
    assert expected_transitions(sim["healthy"]) == []
    # a held shaft leaves the drive's model too: residual beside eq. 19; and its torque is an overload, the
    # cause named (load).  Each clears only on evidence gathered where it showed (core.decision): eq. 19's
    # stalled steps fail every condition, and the motion after the jam clears it; the residual's windows
    # that fit the model again while the shaft is held (the state estimator learns the jam as a load, its
    # M^ off the level before) are no evidence, and the feed it failed in does not come again in these logs;
    # the load clears only on evidence from excited motion that it is gone, seconds of it
    for name in ("faulty", "short"):
        assert sorted(expected_transitions(sim[name])) == [("CLEAR", "unidentifiable"), ("RAISE", "load"),
                                                           ("RAISE", "residual"), ("RAISE", "unidentifiable")]


def test_every_play_is_judged_as_replay_judges_its_capture(run):
    """Each play: all frames on the bus as logged, all taken, the same steps and decisions."""
    assert [p["tag"] for p in run["plays"]][:2] == ["healthy", "faulty"]
    for play in run["plays"]:
        check_play(run, play)


def test_healthy_drive_raises_no_alarm(run):
    (play,) = plays_of(run, "healthy")
    assert check_play(run, play) == []
    alarms = alarms_of(run, play["before"], play["after"], drive=1)
    # its only alarm: "no data", once the log has ended (and, should canplayer have stalled
    # for more than 50 ms within the burst, a "no data" raised and cleared on the way)
    moves = transitions(lines_in(run, "d1", "healthy"), no_data=True)
    assert {m[1] for m in moves} == {"no_data"}
    assert set(faults(alarms)) <= {NO_DATA, CLEARED} and faults(alarms)[-1] == NO_DATA, alarms
    assert faults(alarms).count(CLEARED) == moves.count(("CLEAR", "no_data"))
    assert alarms[-1]["ErrorCode"] == 0xFF00 + NO_DATA


def test_faulty_drive_raises_and_clears_unidentifiable(run):
    """The jam raises ``unidentifiable``; it clears after 200 good steps in a row -- in the
    faulty log itself, or (if the host stalled canplayer within the burst, see
    guest_daemon.settle) in the healthy log played after it."""
    plays = plays_of(run, "faulty")
    assert plays[0]["tag"] == "faulty" and all(p["log"] == "healthy" for p in plays[1:])
    assert ("RAISE", "unidentifiable") in check_play(run, plays[0])
    lo, hi = window(run, "faulty")
    lines = lines_between(run, "d1", lo, hi)
    every = [(t, m) for t, text in lines for m in transitions([text])]
    assert [m for _t, m in every if m[1] == "residual"] == [("RAISE", "residual"), ("CLEAR", "residual")], lines
    moves = [(t, m) for t, m in every if m[1] == "unidentifiable"]
    assert [m for _t, m in moves] == [("RAISE", "unidentifiable"), ("CLEAR", "unidentifiable")], lines
    (t_raise, _), (t_clear, _) = moves
    alarms = alarms_of(run, plays[0]["before"], plays[-1]["after"], drive=1)
    raises = [a for a in alarms if a["Fault"] == UNIDENTIFIABLE]
    r = raises[0]
    assert abs(r["t"] - t_raise) < 1.0, (r, t_raise)
    assert r["DriveId"] == 1 and r["ErrorCode"] == 0xFF00 + UNIDENTIFIABLE
    assert r["ErrorRegister"] == 0x81           # generic + manufacturer: a fault is active
    assert r["Metric"] <= run["_simulated"]["faulty"]["drives"][0]["gamma"]   # the value that decided it
    # repeats every 5 s while active, none after the clear
    assert all(a["t"] < t_clear + 0.5 for a in raises)
    clears = [a for a in alarms if a["Fault"] == CLEARED and abs(a["t"] - t_clear) < 1.0]
    assert clears, (alarms, t_clear)
    assert clears[-1]["DriveId"] == 1 and clears[-1]["ErrorCode"] == 0


def test_alarm_counter_has_no_gap(run):
    """Every alarm frame the daemon sent (Counter 0, 1, 2, ...) reached the bus, and candump."""
    stop = phase(run, "listen_only")["d1_stop"]["stopped_at"]
    counters = [a["Counter"] for a in run["_alarms"] if a["t"] <= stop]
    assert counters == [i % 256 for i in range(len(counters))]
    assert run["daemons"]["d1"]["last"]["alarms"]["sent"] == len(counters)


def test_fault_history_records_the_raises_and_clears(run):
    history = [json.loads(x) for x in run["daemons"]["d1"]["history"].splitlines()]
    lines = [t for _, t in run["daemons"]["d1"]["lines"]]
    for drive, node in (("x-axis", 1), ("w-axis", STORM_NODE)):
        records = [(h["action"].upper(), h["fault"]) for h in history if h["drive"] == drive]
        assert records == transitions(lines, drive=drive, no_data=True)
        assert all(h["node_id"] == node for h in history if h["drive"] == drive)
    judged = [r for r in records if r[1] != "no_data"]
    x_judged = [(h["action"].upper(), h["fault"]) for h in history
                if h["drive"] == "x-axis" and h["fault"] != "no_data"]
    assert x_judged.count(("RAISE", "unidentifiable")) >= 3       # faulty, after up, after re-add
    assert judged == []                                            # w-axis only ever fell silent


# -- 2: odd frames by cansend --------------------------------------------------


def test_odd_frames_are_counted_without_crash_or_alarm(run):
    """cansend: TPDOs of the wrong length, remote frames of known ids, a bus-off error frame
    (reach the daemon, counted by kind); unknown ids, the 29-bit twin of an id, a CAN FD frame
    (kept out by the kernel: the socket filters 11-bit ids and is not FD-enabled).  The
    periodic summary line prints "N malformed"; remote and error frames only the snapshot
    (status socket, monitor, live view) shows."""
    o = phase(run, "odd_frames")
    assert all(s["rc"] == 0 for s in o["sends"]), o["sends"]
    b, a = o["before"], o["after"]
    delta = {k: a["frames"][k] - b["frames"][k] for k in a["frames"]}
    assert delta == {"received": 5, "unknown": 0, "remote": 2, "error_frames": 1, "malformed": 2}, delta
    assert {k: v - b["malformed"].get(k, 0) for k, v in a["malformed"].items()} == {"length": 2}
    assert a["error_frames"].get("bus_off", 0) - b["error_frames"].get("bus_off", 0) == 1
    assert a["errors"] == 0 and o["alive"]
    assert o["summary"], "no periodic summary line with the malformed count"
    assert f"; {a['frames']['malformed']} malformed; " in o["summary"][1], o["summary"]
    # no alarm but the 5 s repeat of the faults active before these frames (the "no data" since the
    # last log, the jam's load that stays raised), and the bus-off error frame's own fault 5
    # (DriveId 0), cleared as soon as frames flow again
    odd = alarms_of(run, b, a)
    assert set(faults(a_ for a_ in odd if a_["DriveId"] != 0)) <= fault_numbers(b["active"]) | {NO_DATA}
    assert [a_["Fault"] for a_ in odd if a_["DriveId"] == 0] in ([BUS, CLEARED], [BUS])
    assert transitions(lines_in(run, "d1", "odd_frames"), no_data=True) == []
    assert not any("ERROR" in x for x in lines_in(run, "d1", "odd_frames"))


# -- 3: the link down and up, deleted and re-added -----------------------------


def test_link_down_and_up(run):
    p = phase(run, "link_down_up")
    assert p["down"]["rc"] == 0 and p["up"]["rc"] == 0
    assert p["down_line"] and p["down_line"][1].startswith("<3>BUS vcan0 (socketcan) down: "), p
    assert p["snap_down"]["bus_state"] == "down"
    assert p["up_line"] and p["up_line"][1] == "<5>BUS vcan0 (socketcan) up"
    assert p["up_line"][0] - p["up"]["t"] < 5
    assert p["snap_up"]["bus_state"] == "up"
    assert check_play(run, p["judged"])[:1] == [("RAISE", "unidentifiable")]
    alarms = alarms_between(run, p["judged"]["play"]["t"], run["marks"]["link_down_up:end"])
    assert UNIDENTIFIABLE in faults(alarms), alarms
    assert not [x for x in lines_in(run, "d1", "link_down_up") if " lost" in x or "ERROR" in x]


def test_link_deleted_and_readded(run):
    p = phase(run, "link_delete")
    assert p["delete"]["rc"] == 0 and p["readd"]["rc"] == 0
    assert p["lost_line"], lines_in(run, "d1", "link_delete")
    assert p["lost_line"][1].startswith("<3>BUS vcan0 (socketcan) lost: ")
    assert p["snap_gone"]["bus_state"] == "gone"
    assert p["up_line"] and p["up_line"][1] == "<5>BUS vcan0 (socketcan) up"
    assert p["snap_up"]["bus_state"] == "up"
    assert check_play(run, p["judged"])[:1] == [("RAISE", "unidentifiable")]
    alarms = alarms_between(run, p["judged"]["play"]["t"], run["marks"]["link_delete:end"])
    assert UNIDENTIFIABLE in faults(alarms), alarms
    # while it was gone (6 s, more than the 5 s repeat) alarms fell due and none could go out
    gone = _alarm_counts_while_gone(p)
    assert gone["sent"] == 0 and sum(gone.values()) >= 2, gone


def _alarm_counts_while_gone(p):
    b, e = p["snap_before"]["alarms"], p["snap_gone_end"]["alarms"]
    return {k: e[k] - b[k] for k in b}


def test_alarms_due_while_the_bus_is_gone_count_as_dropped(run):
    gone = _alarm_counts_while_gone(phase(run, "link_delete"))
    assert gone["suppressed_listen_only"] == 0, gone      # the daemon is not --listen-only
    assert gone["dropped_bus_down"] >= 2, gone


def test_every_stderr_line_has_a_priority_under_no_tui(run):
    """Under --no-tui (and journald) every line carries a ``<N>`` syslog priority, and a bus
    that stays away is reported once ("cannot open ...; retrying"), not at every retry."""
    lines = [t for _, t in run["daemons"]["d1"]["lines"]]
    assert [t for t in lines if not re.match(r"<[0-7]>", t)] == []


# -- 4: kernel filters ---------------------------------------------------------


def test_kernel_filters_keep_unknown_ids_out_of_the_process(run):
    """Floods of ids no profile names never reach the daemon's socket.

    The daemon's own counters say so: ``received`` and ``unknown`` do not move.
    The summary line does not print ``unknown`` (status.summary_line); the
    status socket (``--status-socket``, ``dcdiag-daemon monitor``) carries it.
    """
    k = phase(run, "kernel_filters")
    assert all(f["rc"] == 0 for f in k["floods"]), k["floods"]
    seen: dict = {}
    for _ts, _if, can_id, data in parse_log(Path(k["dump"]["path"]).read_text()):
        key = (can_id, data.startswith("#"))
        seen[key] = seen.get(key, 0) + 1
    # on the bus: 11-bit 0x123, 29-bit 0x181, CAN FD 0x281, 11-bit 0x7FF
    assert seen[(0x123, False)] == 1000 and seen[(0x181, False)] == 300
    assert seen[(0x281, True)] == 100 and seen[(0x7FF, False)] == 100
    b, a, c = k["before"], k["after"], k["control_after"]
    assert a["frames"] == b["frames"]            # not one of the 1,500 frames reached the process
    assert a["frames"]["unknown"] == 0
    # the control: a remote SYNC passes the kernel filter (RTR is not in the mask) and is
    # counted as a remote frame -- the counters are live and visible
    assert c["frames"]["received"] == b["frames"]["received"] + 1
    assert c["frames"]["remote"] == b["frames"]["remote"] + 1 and c["frames"]["unknown"] == 0


# -- 5: a tiny transmit queue under an alarm storm -----------------------------


def test_alarm_storm_on_a_tiny_txqueue(run):
    """``ip link set vcan0 txqueuelen 1`` under an alarm storm.

    What is true on vcan: the link keeps the ``noqueue`` qdisc whatever
    txqueuelen says, and vcan loops each frame back synchronously inside
    send(), so a send never meets a full queue and never fails with ENOBUFS:
    no alarm is dropped for a full queue (``dropped_queue_full`` stays 0).
    The queue-full path is left to the unit tests with a fake bus; seeing it
    here would take a real CAN controller, or a qdisc that holds frames
    (netem, not among this VM's kernel modules).  What the storm does show on
    the real bus: ~40 transitions/s ("no data" raised and cleared every 90 ms
    for two drives) run into the rate bound of 20 frames/s, the newest state
    of each drive goes out in the end (the picture converges), and the receive path is unaffected: every
    storm frame was taken, nothing counted as an error.  The bound holds as
    candump sees it to within 50 ms: no 21 frames within 0.95 s.  To the
    millisecond it does not always (test_alarm_rate_bound_to_the_millisecond).
    """
    s = phase(run, "alarm_storm")
    assert s["txqueuelen"]["rc"] == 0 and s["tx_queue_len"] == "1"
    assert "noqueue" in s["qdisc"]
    b, a = s["before"], s["after"]
    frames = run["config"]["logs"]["storm"]["frames"]
    assert a["frames"]["received"] - b["frames"]["received"] == frames     # the receive path
    assert a["errors"] == 0 and a["frames"]["malformed"] == b["frames"]["malformed"]
    assert a["alarms"]["dropped_queue_full"] == 0 and a["alarms"]["send_errors"] == 0
    storm_alarms = alarms_of(run, b, a)
    ts = [x["t"] for x in storm_alarms]
    sent = a["alarms"]["sent"] - b["alarms"]["sent"]
    assert ts and ts[0] >= s["play"]["t"] - 0.1
    lines = [t for _, t in s["lines"]]
    x_moves, w_moves = transitions(lines, no_data=True), transitions(lines, no_data=True, drive="w-axis")
    moves = x_moves + w_moves
    # the newest state goes out, not a queue of stale transitions: each transition's frame went
    # out, or a newer state of its drive did instead (superseded)
    superseded = a["alarms"]["superseded"] - b["alarms"]["superseded"]
    assert sent + superseded >= len(moves)
    # and the picture converged: each drive's last frame says its last transition (but for the repeats
    # of the faults active before the storm: the jam's load stays raised and is repeated every 5 s)
    repeated = fault_numbers(b["active"]) - {NO_DATA}
    for node, drive_moves in ((1, x_moves), (STORM_NODE, w_moves)):
        last = [x for x in storm_alarms if x["DriveId"] == node and x["Fault"] not in repeated][-1]
        assert last["Fault"] == (NO_DATA if drive_moves[-1][0] == "RAISE" else CLEARED), (node, last, drive_moves)
    assert [m for m in moves if m[1] != "no_data"] == []
    assert {x["DriveId"] for x in storm_alarms} == {1, STORM_NODE}
    # the storm was one: more transitions a second than the bound lets out
    storm_seconds = s["play"]["end"] - s["play"]["t"]
    assert len(moves) / storm_seconds > 1.5 * MAX_ALARM_RATE, (len(moves), storm_seconds)
    # the bound on candump's clock, less 50 ms (see test_alarm_rate_bound_to_the_millisecond)
    spans = _spans(ts)
    assert min(spans) > 0.95, min(spans)
    assert sum(1 for x in spans if x < 1.5) >= 3        # and the storm ran into it, more than once


def _spans(ts):
    """Time from each alarm frame to the 20th after it: the bound wants every one over 1 s."""
    return [ts[i + MAX_ALARM_RATE] - ts[i] for i in range(len(ts) - MAX_ALARM_RATE)]


def test_alarm_rate_bound_to_the_millisecond(run):
    """No 21 alarm frames within one second on candump's clock, to the microsecond."""
    s = phase(run, "alarm_storm")
    ts = [x["t"] for x in alarms_of(run, s["before"], s["after"])]
    assert min(_spans(ts)) > 1.0


# -- 6: --listen-only -----------------------------------------------------------


def test_listen_only_sends_nothing(run):
    p = phase(run, "listen_only")
    assert p["d1_stop"]["exit_code"] == 0
    assert p["d2_opened"], run["daemons"]["d2"]["lines"]
    j = p["judged"]
    assert check_play(run, j)[:1] == [("RAISE", "unidentifiable")]     # it judged, and would have alarmed
    assert j["after"]["alarms"]["sent"] == 0
    assert j["after"]["alarms"]["suppressed_listen_only"] > 0
    # on the bus while it judged the jam: the log's frames and nothing else
    captured = parse_log(Path(j["dump"]["path"]).read_text())
    others = [c for c in captured if c[2] not in DRIVE_IDS | {MARKER_ID}]
    assert others == []
    d1_gone = p["d1_stop"]["stopped_at"] + p["d1_stop"]["stop_seconds"]
    assert [x for x in run["_alarms"] if x["t"] > d1_gone] == []
    assert p["d2_stop"]["exit_code"] == 0
    summary = run["daemons"]["d2"]["stdout"].splitlines()[0]
    assert summary.startswith("summary: bus vcan0 (socketcan) up; 1 drives; ") and "; 0 alarms sent;" in summary


def test_closing_summary(run):
    out = run["daemons"]["d1"]["stdout"].splitlines()
    assert out[0].startswith("summary: bus vcan0 (socketcan) up; 2 drives; "), out
    assert re.search(r"; \d+ alarms sent; \d+ malformed; faults: ", out[0]), out[0]
    assert out[1].startswith("  x-axis (node 1): ")
