"""Replay (``commands.replay``, as the command reads the file) against LogReader's bare iteration.

The candump log holds the eight drives' frames (``drives.stream``), written
once with python-can's own writer into the cache.  Both passes read the same
file in the same run; the second file read finds it in the page cache like
the first, since the first pass warms it.
"""

from __future__ import annotations

import can

from dcdiag_daemon.codec import DEFAULT_NODE_ID
from dcdiag_daemon.commands.replay import Replay, replay_file

from . import drives
from .common import Stopwatch, rate, result

TARGET_SHARE = 0.8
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


def bare(path) -> tuple[int, float]:
    n = 0
    with Stopwatch() as watch:
        for _ in can.LogReader(str(path)):
            n += 1
    return n, watch.seconds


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
    read, read_seconds = bare(path)
    replayed, replay_seconds, r = replay(path, profiles)
    bare_rate, replay_rate = rate(read, read_seconds), rate(replayed, replay_seconds)
    share = replay_rate / bare_rate
    report = r.report()
    figures = {"frames": read, "log_bytes": path.stat().st_size, "logreader_frames_per_s": round(bare_rate),
               "replay_frames_per_s": round(replay_rate), "share": round(share, 3),
               "logreader_us_per_frame": round(1e6 * read_seconds / read, 3),
               "replay_us_per_frame": round(1e6 * replay_seconds / replayed, 3),
               "steps_judged": sum(d["steps_evaluated"] for d in report["drives"]),
               "faults": sum(len(d["faults"]) for d in report["drives"])}
    return result("replay", figures, f"replay >= {TARGET_SHARE:g} x LogReader's bare rate", share >= TARGET_SHARE,
                  quick)
