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
"""

from __future__ import annotations

import argparse
import json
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

    def __init__(self, profiles, seed: int):
        self.rng = random.Random(seed)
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
        kind = rng.randrange(5)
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


PARTS = {
    # name: (function, its size in the long form, in --quick)
    "pipeline_fuzz": (pipeline_fuzz, 1_000_000, 50_000),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.reliability", description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", metavar="PART", help=f"parts to run (default: all): {', '.join(PARTS)}")
    parser.add_argument("--quick", action="store_true", help="the sizes of the short form")
    parser.add_argument("--seed", type=int, default=14, help="the fuzzers' seed (default 14)")
    args = parser.parse_args(argv)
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
