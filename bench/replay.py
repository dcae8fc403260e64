"""Replay (``commands.replay``, as the command reads the file) against LogReader's bare iteration.

The candump log holds the eight drives' frames (``drives.stream``), written
once with python-can's own writer into the cache.  Four passes over it,
interleaved and each the best of three, as the pipeline benchmark does (a
neighbour's burst of load slows one pass, not the comparison; the first
warms the page cache for all):

* ``logreader``: python-can's ``LogReader`` alone, a ``can.Message`` a line;
* ``parser``: replay's own reading of the log alone (``logfiles.read_frames``,
  which reads a .log by ``candump.read_candump``);
* ``judging``: replay's judging alone (``Replay.feed_frame`` and ``finish``:
  log clock, pipeline, alarms, fault log), fed frames parsed beforehand in
  chunks, off the clock;
* ``replay``: the two together, as ``dcdiag-daemon replay`` runs them.

"Replay is faster than LogReader" then says what it measures: the parser
costs less per line than LogReader, and the judging what is left.
"""

from __future__ import annotations

from itertools import islice

import can

from dcdiag_daemon.codec import DEFAULT_NODE_ID
from dcdiag_daemon.commands.replay import Replay, replay_file
from dcdiag_daemon.logfiles import read_frames

from . import drives
from .common import Stopwatch, rate, result

TARGET_SHARE = 0.8
ROUNDS = 3
CHUNK = 100_000  # frames parsed ahead of the judging pass at a time: memory stays bounded
T0 = 1_700_000_000.0  # log time of the first frame, as a recording's epoch timestamps


def log_file(n_frames: int):
    """A candump .log of ``n_frames`` frames, written once."""
    path = drives.cache_path(f"replay-{n_frames}.log")
    if not path.exists():
        tmp = path.with_name(path.stem + ".tmp.log")  # the writer picks its format by the suffix
        with can.Logger(str(tmp)) as writer:
            for t, can_id, data, extended in drives.stream(n_frames, T0):
                writer.on_message_received(can.Message(timestamp=t, arbitration_id=can_id, data=data,
                                                       is_extended_id=extended, channel="vcan0"))
        tmp.replace(path)
    return path


def read_only(frames) -> tuple[int, float]:
    """(frames, seconds) of iterating ``frames()``, a reader of the log, and nothing else."""
    n = 0
    with Stopwatch() as watch:
        for _ in frames():
            n += 1
    return n, watch.seconds


def judging(path, profiles) -> tuple[int, float]:
    """Seconds of ``Replay.feed_frame`` over every frame and ``finish``, the reading between the chunks not counted."""
    r = Replay(profiles, DEFAULT_NODE_ID)
    frames = read_frames(str(path))
    seconds = 0.0
    while chunk := list(islice(frames, CHUNK)):
        feed = r.feed_frame
        with Stopwatch() as watch:
            for frame in chunk:
                feed(*frame)
        seconds += watch.seconds
    with Stopwatch() as watch:
        r.finish()  # what the log clock still holds
    return r.frames, seconds + watch.seconds


def replay(path, profiles) -> tuple[int, float, Replay]:
    """What ``dcdiag-daemon replay`` does with the file."""
    r = Replay(profiles, DEFAULT_NODE_ID)
    with Stopwatch() as watch:
        replay_file(r, str(path))
    return r.frames, watch.seconds, r


def run(quick: bool) -> dict:
    n = 10**6 if quick else 10**7
    path = log_file(n)
    profiles = drives.eight_drives()
    best = dict.fromkeys(("logreader", "parser", "judging", "replay"), float("inf"))
    counts = {}
    for _ in range(ROUNDS):
        for name, measure in (("logreader", lambda: read_only(lambda: can.LogReader(str(path)))),
                              ("parser", lambda: read_only(lambda: read_frames(str(path)))),
                              ("judging", lambda: judging(path, profiles))):
            counts[name], seconds = measure()
            best[name] = min(best[name], seconds)
        counts["replay"], seconds, r = replay(path, profiles)
        best["replay"] = min(best["replay"], seconds)
    frames = counts["logreader"]
    assert all(count == frames for count in counts.values()), counts  # every pass read the whole log
    share = rate(frames, best["replay"]) / rate(frames, best["logreader"])
    report = r.report()
    figures = {"frames": frames, "log_bytes": path.stat().st_size, "rounds": ROUNDS,
               "logreader_frames_per_s": round(rate(frames, best["logreader"])),
               "replay_frames_per_s": round(rate(frames, best["replay"])), "share": round(share, 3),
               **{f"{name}_us_per_frame": round(1e6 * seconds / frames, 3) for name, seconds in best.items()},
               "steps_judged": sum(d["steps_evaluated"] for d in report["drives"]),
               "faults": sum(len(d["faults"]) for d in report["drives"])}
    return result("replay", figures, f"replay >= {TARGET_SHARE:g} x LogReader's bare rate", share >= TARGET_SHARE,
                  quick)
