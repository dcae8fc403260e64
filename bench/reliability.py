"""``python -m bench.reliability [--quick] [--seed N] [PART ...]``: the reliability campaign of issue 14.

Each part prints one JSON line (as ``python -m bench`` does): what it did,
what went wrong (crashes, false alarms, counts that do not add up), and
whether it ran clean.  Exit status 0 when every part ran clean.  The short
form of every part runs in the test suite (tests/test_reliability.py, marker
``reliability``); this is the long form, whose figures docs/reliability.md
gives.  Every part is seeded: ``--seed`` reruns one exactly.

Parts:

``pipeline_fuzz``
    The eight drives of the benchmarks (bench/drives.py), serviceable,
    interleaved with fuzzed frames: foreign ids (11 and 29 bit), remote
    frames on any id, error frames, frames of a drive's own ids with a wrong
    length, and frames of random content on one "victim" drive's own ids.
    No exception may escape, the counters must equal what was sent (unknown,
    remote, error frames, malformed per drive and kind), and no drive but
    the victim may raise a fault.

``kill9``
    The daemon in a child process (``--child``), judging drives that a player
    thread in the same process stalls and frees on a seeded schedule, on
    python-can's virtual bus, with a second bus writing down every alarm frame
    it hears; killed with SIGKILL at random moments and started again on the
    same state directory, over and over; a last run with every drive well.
    Then: every drive's last alarm frame on the bus is its clear, the
    history holds no fault raised and not cleared, every alarm heard is a
    fault the history knows, and no history line is unreadable.

``storm``
    The daemon in process on a scripted bus and a fake monotonic clock: 32
    drives at 1 kHz (node ids 1-32), three in four stalling and running well
    on seeded schedules and all of those stalling at once at 1 s; the wall
    clock the frames are stamped on stepped every 2 s by up to an hour
    either way; the same profiles reloaded every 3 s; 16 fuzzed frames a
    step among the drives' 65 (foreign, remote, malformed: pipeline_fuzz's
    fuzzer), so ~20 % of what the daemon receives is garbage.  Then: never more than
    the rate bound's alarm frames in a second, no fault ever on a drive
    never stalled, no second raise of an active fault, the faults active on
    the bus (each drive's last alarm frame) those the history holds active,
    and no exception.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import cantools

from dcdiag_daemon.codec import SYNC_ID
from dcdiag_daemon.pipeline import Pipeline

from . import drives
from .common import Stopwatch, rate

# what a fuzzed frame is: (t, can_id, data, is_extended, is_remote, is_error), as candump.read_candump yields
Fuzzed = tuple[float, int, bytes, bool, bool, bool]

FUZZ_PER_FRAME = 1.0  # fuzzed frames per healthy frame, on average
VICTIM = 0  # index of the drive whose own ids get frames of random content
FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)


@dataclass
class Sent:
    """What the fuzzer sent, by kind: the counts the pipeline must report."""

    healthy: int = 0
    foreign: int = 0  # data frames of ids nobody here uses
    remote: int = 0  # remote frames of the drives' ids and SYNC
    remote_foreign: int = 0  # remote frames of other ids: those are foreign too
    error: int = 0
    garbage: int = 0  # right length, random content, on the victim's ids
    malformed: dict[tuple[int, str], int] = field(default_factory=Counter)  # (drive index, kind)

    @property
    def fuzzed(self) -> int:
        return self.foreign + self.remote + self.remote_foreign + self.error + self.garbage + sum(self.malformed.values())


class Fuzzer:
    """Fuzzed frames for ``profiles``, seeded: the same seed gives the same frames."""

    KINDS = (0, 1, 2, 3, 4)  # foreign, remote, error frame, malformed, the victim's garbage

    def __init__(self, profiles, seed: int, kinds: tuple[int, ...] = KINDS):
        self.rng = random.Random(seed)
        self.kinds = kinds
        # each drive's own frames, read from the DBC with cantools, not from the daemon's decoder
        self.own_frames: dict[int, tuple[int, int]] = {}  # can id: (drive index, length)
        for index, profile in enumerate(profiles):
            dbc = cantools.database.load_file(profile.frames.dbc)
            for name in sorted({ref.message for ref in profile.frames.roles().values()}):
                message = dbc.get_message_by_name(name)
                self.own_frames[message.frame_id + profile.frames.id_offset] = (index, message.length)
        self.own_ids = sorted(self.own_frames)
        self.bus_ids = set(self.own_ids) | {SYNC_ID}
        self.sent = Sent()

    def frames(self, healthy: Iterable[drives.Frame], per_frame: float = FUZZ_PER_FRAME) -> Iterator[Fuzzed]:
        """``healthy`` with fuzzed frames among them, each at its healthy neighbour's time."""
        rng, sent = self.rng, self.sent
        for t, can_id, data, extended in healthy:
            sent.healthy += 1
            yield t, can_id, data, extended, False, False
            n = int(per_frame) + (rng.random() < per_frame % 1)
            for _ in range(n):
                yield self.one(t)

    def one(self, t: float) -> Fuzzed:
        rng, sent = self.rng, self.sent
        kind = rng.choice(self.kinds)
        if kind == 0:  # a foreign frame: an id of nobody here, any length
            sent.foreign += 1
            if rng.random() < 0.5:
                return t, rng.randrange(1 << 29), self._payload(), True, False, False
            while True:
                can_id = rng.randrange(1 << 11)
                if can_id not in self.bus_ids:
                    return t, can_id, self._payload(), False, False, False
        if kind == 1:  # a remote frame, on any id: it carries no data
            can_id = rng.choice((rng.randrange(1 << 11), rng.choice(self.own_ids), SYNC_ID))
            if can_id in self.bus_ids:
                sent.remote += 1
            else:
                sent.remote_foreign += 1
            return t, can_id, b"", False, True, False
        if kind == 2:  # an error frame of any class
            sent.error += 1
            return t, rng.randrange(1 << 29), rng.randbytes(8), True, False, True
        can_id = rng.choice(self.own_ids)
        index, length = self.own_frames[can_id]
        if kind == 3 or index != VICTIM:  # a drive's own id, a wrong length: malformed, counted
            wrong = length
            while wrong == length:
                wrong = self._length()
            sent.malformed[(index, "length")] += 1
            return t, can_id, rng.randbytes(wrong), False, False, False
        sent.garbage += 1  # the right length, any content: the victim may alarm, nothing may crash
        return t, can_id, rng.randbytes(length), False, False, False

    def _length(self) -> int:
        """Any length of a classical or an FD frame."""
        return self.rng.choice((self.rng.randrange(9), self.rng.choice(FD_LENGTHS)))

    def _payload(self) -> bytes:
        return self.rng.randbytes(self._length())


def pipeline_fuzz(n_healthy: int, seed: int) -> dict:
    """The pipeline_fuzz part: figures, and ``clean`` when nothing went wrong."""
    profiles = drives.eight_drives()
    fuzzer = Fuzzer(profiles, seed)
    healthy = list(drives.stream(n_healthy))
    pipeline = Pipeline(profiles, healthy[0][0])
    crashes = 0
    false_alarms: Counter[str] = Counter()
    with Stopwatch() as watch:
        for t, can_id, data, extended, remote, error in fuzzer.frames(healthy):
            try:
                if error:
                    pipeline.on_error_frame()
                    continue
                events = pipeline.on_frame(can_id, data, t, extended, remote)
            except Exception:  # noqa: BLE001 - a crash is what this counts
                crashes += 1
                continue
            for drive, event in events:
                index = pipeline.drives.index(drive)
                if index != VICTIM:
                    false_alarms[f"{drive.profile.name} {event.kind.label} {event.transition.value}"] += 1
    sent = fuzzer.sent
    counts = pipeline.counts
    malformed = {(i, kind): n for i, d in enumerate(pipeline.drives) for kind, n in d.malformed.items() if n}
    sent_malformed = {key: n for key, n in sent.malformed.items() if n}
    mismatches = {
        "received": (counts.received, sent.healthy + sent.fuzzed),
        "unknown": (counts.unknown, sent.foreign + sent.remote_foreign),
        "remote": (counts.remote, sent.remote),
        "error_frames": (counts.error_frames, sent.error),
    }
    mismatches = {k: v for k, v in mismatches.items() if v[0] != v[1]}
    if malformed != sent_malformed:
        mismatches["malformed"] = (sorted(malformed.items()), sorted(sent_malformed.items()))
    figures = {
        "seed": seed, "drives": len(profiles), "healthy_frames": sent.healthy, "fuzzed_frames": sent.fuzzed,
        "foreign": sent.foreign + sent.remote_foreign, "remote": sent.remote, "error_frames": sent.error,
        "malformed_sent": sum(sent.malformed.values()), "victim_garbage": sent.garbage,
        "crashes": crashes, "false_alarms": dict(false_alarms), "count_mismatches": mismatches,
        "frames_per_s": round(rate(sent.healthy + sent.fuzzed, watch.seconds)),
    }
    return {"part": "pipeline_fuzz", "figures": figures,
            "clean": crashes == 0 and not false_alarms and not mismatches}


KILL9_DRIVES = 3
KILL9_PERIOD = 1.3  # s: each drive stalls for a period and runs well for one, drive i shifted by i/3 of it
ALARM_ID = 0x0FE  # EMCY of the daemon's default node id 0x7E


def kill9_child(state: str, heard: str, lifetime: float, healthy: bool) -> None:
    """One life of the daemon: judge until ``lifetime`` s, unless killed first (which is the point)."""
    import struct
    import threading
    import time

    import can

    from dcdiag_daemon.daemon import Daemon, DaemonOptions, Hooks
    from dcdiag_daemon.engine import HistoryWriter
    from dcdiag_daemon.history import FaultHistory
    from dcdiag_daemon.commands.run import _carry_over

    profiles = kill9_profiles()
    channel = "kill9"
    history = FaultHistory(state)
    stop = threading.Event()
    daemon = None

    def on_ready():
        _carry_over(daemon, history)

    daemon = Daemon(lambda ids: can.Bus(channel, interface="virtual"), Pipeline(profiles, time.time()), channel,
                    None, DaemonOptions(node_id=0x7E), Hooks(on_ready=on_ready), observers=[HistoryWriter(history)])
    listener = can.Bus(channel, interface="virtual")
    # stamped on the 1 ms grid, as a drive's frames are: a sleep late under load is no gap in the steps
    player = can.Bus(channel, interface="virtual", preserve_timestamps=True)
    epoch = float(os.environ.get("DCDIAG_KILL9_EPOCH", "0"))

    def play() -> None:
        k = 0
        start, wall = time.monotonic(), time.time()
        while not stop.is_set():
            t = wall + k * 1e-3
            for i, p in enumerate(profiles):
                phase = int((t - epoch) / KILL9_PERIOD + i / len(profiles)) % 2
                speed = 100.0 if healthy or phase == 0 else 0.0
                if i == 0:
                    player.send(can.Message(timestamp=t, arbitration_id=0x080, data=b"", is_extended_id=False))
                player.send(can.Message(timestamp=t, arbitration_id=0x180 + p.node_id, is_extended_id=False,
                                        data=struct.pack("<ii", round(speed * (t - epoch) % 1000 / 1e-4),
                                                         round(speed / 1e-4))))
                player.send(can.Message(timestamp=t, arbitration_id=0x280 + p.node_id, is_extended_id=False,
                                        data=struct.pack("<hih", 100, round(100.0 / 1e-4), 3000)))
            k += 1
            time.sleep(max(0.0, start + k * 1e-3 - time.monotonic()))

    def listen() -> None:
        with open(heard, "a", encoding="ascii") as out:
            while not stop.is_set():
                msg = listener.recv(0.05)
                if msg is not None and msg.arbitration_id == ALARM_ID:
                    out.write(f"{msg.data[3]} {msg.data[4]}\n")  # DriveId, Fault (drives/dcdiag.dbc)
                    out.flush()

    threads = [threading.Thread(target=play, daemon=True), threading.Thread(target=listen, daemon=True)]
    for thread in threads:
        thread.start()
    threading.Timer(lifetime, daemon.stop_requested.set).start()
    daemon.run()
    stop.set()
    for thread in threads:
        thread.join()
    history.close()
    listener.shutdown()
    player.shutdown()


def kill9_profiles():
    from dataclasses import replace

    from dcdiag_daemon.codec import SHIPPED_DRIVES
    from dcdiag_daemon.profiles import load_profiles

    x = next(p for p in load_profiles([SHIPPED_DRIVES]) if p.name == "x-axis")
    # without the voltage channel: the stalls here are made on paper (the current and angle do not follow),
    # which the state estimator's detectors would judge too; the campaign is about faults surviving SIGKILL
    return [replace(x, name=f"x-axis-{n}", node_id=n, frames=replace(x.frames, id_offset=n, voltage=None))
            for n in range(1, KILL9_DRIVES + 1)]


def kill9(kills: int, seed: int) -> dict:
    """The kill9 part: ``kills`` lives ended by SIGKILL, then a last one with every drive well."""
    import subprocess
    import tempfile
    import time

    from dcdiag_daemon.history import FaultHistory

    rng = random.Random(seed)
    work = tempfile.mkdtemp(prefix="dcdiag-kill9-")
    state, heard = os.path.join(work, "state"), os.path.join(work, "heard.txt")
    env = dict(os.environ, DCDIAG_KILL9_EPOCH=str(time.time()))
    killed = 0
    for _ in range(kills):
        child = subprocess.Popen([sys.executable, "-m", "bench.reliability", "--child", state, heard, "60", "0"],
                                 env=env, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(1.0, 3.0))  # start-up, then some raises and clears
        child.kill()
        child.wait()
        killed += child.returncode == -9
    last = subprocess.run([sys.executable, "-m", "bench.reliability", "--child", state, heard, "2.5", "1"],
                          env=env, stderr=subprocess.PIPE, text=True, timeout=120)
    history = FaultHistory(state)
    records = history.recent(10**6)
    active = history.active()
    skipped = history.skipped_lines
    with open(heard, encoding="ascii") as f:
        frames = [tuple(int(v) for v in line.split()) for line in f if line.strip()]
    nodes = {p.node_id: p.name for p in kill9_profiles()}
    last_frame = {}
    for drive_id, fault in frames:
        last_frame[drive_id] = fault
    known = {(r.node_id, r.fault) for r in records if r.action == "raise"}
    labels = {1: "unidentifiable", 2: "measuring_system", 3: "limit_exceeded", 4: "no_data", 5: "bus"}
    unknown_alarms = sorted({(d, f) for d, f in frames if f and (d, labels.get(f, str(f))) not in known})
    not_cleared = sorted(n for n in nodes if last_frame.get(n, 0) != 0 and n in last_frame)
    figures = {"seed": seed, "kills": killed, "drives": len(nodes), "alarm_frames_heard": len(frames),
               "raises_recorded": sum(r.action == "raise" for r in records),
               "clears_recorded": sum(r.action == "clear" for r in records),
               "active_in_history_at_end": [(r.drive, r.fault) for r in active],
               "drives_whose_last_alarm_is_not_a_clear": not_cleared,
               "alarms_heard_unknown_to_the_history": unknown_alarms, "unreadable_history_lines": skipped,
               "last_run_exit": last.returncode}
    clean = (killed == kills and not active and not not_cleared and not unknown_alarms and skipped == 0
             and last.returncode == 0 and figures["raises_recorded"] > 0)
    return {"part": "kill9", "figures": figures, "clean": clean}


STORM_PERIOD = (4.0, 8.0)  # s: each stalling drive stalls and runs well for a period drawn from this
WALL_STEPS_EVERY = 2.0  # s of the campaign between steps of the wall clock, a random size either way
RELOADS_EVERY = 3.0  # s between reloads of the same profiles (each drive keeps its state)
SETTLE = 3.0  # s at the end with every drive well
STORM_FUZZ = 16  # fuzzed frames a step among the 65 of the drives


def storm_profiles(n: int):
    from dataclasses import replace

    from dcdiag_daemon.codec import SHIPPED_DRIVES
    from dcdiag_daemon.profiles import load_profiles

    x = next(p for p in load_profiles([SHIPPED_DRIVES]) if p.name == "x-axis")
    return [replace(x, name=f"x-axis-{k}", node_id=k, frames=replace(x.frames, id_offset=k)) for k in range(1, n + 1)]


class _StormClocks:
    """A monotonic clock the bus advances, and a wall clock stepped either way on a seeded schedule."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.mono = 0.0
        self.wall_offset = 1.75e9
        self.steps = 0
        self._next_step = WALL_STEPS_EVERY

    def monotonic(self) -> float:
        return self.mono

    def wall(self) -> float:
        return self.mono + self.wall_offset

    def advance(self, t: float) -> None:
        self.mono = max(self.mono, t)
        if self.mono >= self._next_step:
            self._next_step += WALL_STEPS_EVERY
            self.wall_offset += self.rng.choice((-1, 1)) * self.rng.uniform(1.0, 3600.0)
            self.steps += 1


class _StormBus:
    """Every drive's frames at 1 kHz on the monotonic clock, stamped on the wall clock; the alarms it is sent."""

    def __init__(self, clocks, profiles, schedule, duration, daemon_ref, seed):
        import struct

        self.clocks, self.daemon_ref = clocks, daemon_ref
        self.sent: list[tuple[float, int, int]] = []  # (monotonic time, DriveId, Fault)
        self._pack = struct.pack
        self._profiles, self._schedule, self._duration = profiles, schedule, duration
        self._queue: list = []
        self._k = 0
        self._next_reload = RELOADS_EVERY
        self.reloads = 0
        # foreign, remote and malformed frames among the drives' (no error frames, no garbage of a
        # drive's own: those may alarm, and the storm checks that no healthy drive is alarmed)
        self.fuzzer = Fuzzer(profiles, seed, kinds=(0, 1, 3))

    def _fill(self) -> None:
        import can

        t = self._k * 1e-3
        self._k += 1
        wall = self.clocks.wall()
        pack = self._pack
        self._queue.append((t, can.Message(timestamp=wall + (t - self.clocks.mono), arbitration_id=0x080, data=b"",
                                           is_extended_id=False)))
        for p in self._profiles:
            speed = 0.0 if stalled(self._schedule[p.node_id], t) else 100.0
            stamp = wall + (t - self.clocks.mono)
            self._queue.append((t, can.Message(timestamp=stamp, arbitration_id=0x180 + p.node_id, is_extended_id=False,
                                               data=pack("<ii", round(speed * t % 1000 / 1e-4), round(speed / 1e-4)))))
            self._queue.append((t, can.Message(timestamp=stamp, arbitration_id=0x280 + p.node_id, is_extended_id=False,
                                               data=pack("<hih", 100, round(100.0 / 1e-4), 3000))))
        for _ in range(STORM_FUZZ):
            _, can_id, data, extended, remote, _ = self.fuzzer.one(stamp)
            self._queue.append((t, can.Message(timestamp=stamp, arbitration_id=can_id, data=data, is_extended_id=extended,
                                               is_remote_frame=remote, is_fd=len(data) > 8)))
        self._queue.reverse()

    def recv(self, timeout=None):
        if not self._queue:
            if self._k * 1e-3 >= self._duration:
                self.daemon_ref[0].stop_requested.set()
                return None
            self._fill()
        t, msg = self._queue.pop()
        self.clocks.advance(t)
        if t >= self._next_reload:
            self._next_reload += RELOADS_EVERY
            self.daemon_ref[0].reload_requested.set()
            self.reloads += 1
        return msg

    def send(self, msg, timeout=None):
        if msg.arbitration_id == ALARM_ID:  # not the heartbeat
            self.sent.append((self.clocks.mono, msg.data[3], msg.data[4]))  # DriveId, Fault (drives/dcdiag.dbc)

    def set_filters(self, filters):
        pass

    def shutdown(self):
        pass


def stalled(periods: list[tuple[float, float]], t: float) -> bool:
    return any(a <= t < b for a, b in periods)


def storm(duration: float, seed: int, drives: int = 32) -> dict:
    """The storm part: ``drives`` drives for ``duration`` s of the campaign's clock."""
    import tempfile
    import threading
    from collections import deque

    from dcdiag_daemon.daemon import Daemon, DaemonOptions, Hooks
    from dcdiag_daemon.engine import HistoryWriter
    from dcdiag_daemon.history import FaultHistory

    rng = random.Random(seed)
    profiles = storm_profiles(drives)
    schedule: dict[int, list[tuple[float, float]]] = {}
    well_from = duration - SETTLE  # the last seconds every drive runs well: every fault must clear
    for p in profiles:
        periods, t = [], 0.5
        if p.node_id % 4:  # every fourth drive is never stalled: it must never be alarmed
            while t < well_from - 1.0:
                length = rng.uniform(*STORM_PERIOD)
                periods.append((t, min(t + length, well_from)))
                t += 2 * length
        schedule[p.node_id] = periods
    everyone = 1.0  # the storm: every stalling drive stalls at once here, whatever its schedule
    for p in profiles:
        if p.node_id % 4:
            schedule[p.node_id].append((everyone, everyone + 1.0))
    clocks = _StormClocks(rng)
    history = FaultHistory(tempfile.mkdtemp(prefix="dcdiag-storm-"))
    ref: list = []
    bus = _StormBus(clocks, profiles, schedule, duration, ref, seed)
    loaded = threading.Event()

    def reload():
        loaded.set()
        return profiles

    daemon = Daemon(lambda ids: bus, Pipeline(profiles, 0.0), "storm", None, DaemonOptions(node_id=0x7E),
                    Hooks(reload=reload), clock=clocks.monotonic, wall=clocks.wall, observers=[HistoryWriter(history)])
    ref.append(daemon)
    with Stopwatch() as watch:
        daemon.run()
    records = history.recent(10**6)
    # the bound: no more than max_rate alarm frames within any second of the monotonic clock
    window: deque[float] = deque()
    worst = 0
    for t, _, _ in bus.sent:
        window.append(t)
        while window[0] <= t - 1.0:
            window.popleft()
        worst = max(worst, len(window))
    never_stalled = {p.name for p in profiles if not schedule[p.node_id]}
    false_alarms = sorted({r.drive for r in records if r.drive in never_stalled})
    raises = Counter((r.drive, r.fault) for r in records if r.action == "raise")
    clears = Counter((r.drive, r.fault) for r in records if r.action == "clear")
    doubled = sorted(k for k in raises if raises[k] - clears[k] > 1)  # a second raise without a clear between
    # after the last seconds all well: nothing active in the history, every drive's last alarm frame a clear
    active = sorted({r.drive for r in history.active()})
    last: dict[int, int] = {}
    for _, drive_id, fault in bus.sent:
        last[drive_id] = fault
    latched = sorted(d for d, f in last.items() if f)
    counts = daemon.engine.alarms.counts
    figures = {"seed": seed, "drives": drives, "seconds": duration, "frames": daemon.engine.pipeline.counts.received,
               "fuzzed_frames": bus.fuzzer.sent.fuzzed, "malformed": daemon.engine.pipeline.counts.malformed,
               "malformed_sent": sum(bus.fuzzer.sent.malformed.values()),
               "wall_clock_steps": clocks.steps, "reloads": bus.reloads, "alarm_frames": len(bus.sent),
               "most_alarm_frames_in_a_second": worst, "max_rate": daemon.engine.alarms.max_rate,
               "raises": sum(raises.values()), "clears": sum(clears.values()), "superseded": counts.superseded,
               "errors": daemon.engine.status.errors, "false_alarms": false_alarms, "second_raises": doubled,
               "active_in_history_at_end": active, "drives_whose_last_alarm_is_not_a_clear": latched,
               "frames_per_s": round(rate(daemon.engine.pipeline.counts.received, watch.seconds))}
    clean = (worst <= daemon.engine.alarms.max_rate and not false_alarms and not doubled and not active and not latched
             and figures["malformed"] == figures["malformed_sent"]
             and daemon.engine.status.errors == 0 and bus.reloads > 0 and loaded.is_set())
    return {"part": "storm", "figures": figures, "clean": clean}


PARTS = {
    # name: (function, its size in the long form, in --quick)
    "pipeline_fuzz": (pipeline_fuzz, 1_000_000, 50_000),
    "kill9": (kill9, 24, 3),
    "storm": (storm, 60.0, 6.0),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.reliability", description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", metavar="PART", help=f"parts to run (default: all): {', '.join(PARTS)}")
    parser.add_argument("--quick", action="store_true", help="the sizes of the short form")
    parser.add_argument("--seed", type=int, default=14, help="the fuzzers' seed (default 14)")
    parser.add_argument("--child", nargs=4, metavar=("STATE", "HEARD", "LIFETIME", "HEALTHY"),
                        help=argparse.SUPPRESS)  # one life of the kill9 part's daemon
    args = parser.parse_args(argv)
    if args.child:
        state, heard, lifetime, healthy = args.child
        kill9_child(state, heard, float(lifetime), healthy == "1")
        return 0
    unknown = set(args.parts) - set(PARTS)
    if unknown:
        parser.error(f"no part {', '.join(sorted(unknown))}; there are {', '.join(PARTS)}")
    clean = True
    for name in args.parts or PARTS:
        function, long_size, quick_size = PARTS[name]
        line = function(quick_size if args.quick else long_size, args.seed)
        clean &= line["clean"]
        print(json.dumps(line), flush=True)
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
