"""Resident memory after 10^5 and after 10^7 frames through the daemon's pipeline, fed in process.

VmRSS from /proc/self/status, in a process of its own (the benchmark runner
starts one per benchmark).  The frames are made as they are fed, from the
cached block (``drives.stream``), so that the feed itself holds nothing.
With ``--quick``: after 10^5 and after 10^6 frames.
"""

from __future__ import annotations

import gc
from collections import Counter

from dcdiag_daemon.engine import Callbacks

from . import drives
from .common import result

TARGET_GROWTH_MB = 5.0
EARLY = 10**5


def rss_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def run(quick: bool) -> dict:
    total = 10**6 if quick else 10**7
    engine = drives.engine(drives.eight_drives())
    on_frame = engine.on_frame
    events = Counter()  # by kind: constant memory
    engine.observers.append(Callbacks(on_fault=lambda drive, event, now: events.update((event.kind,))))
    drives.block()  # loaded before the first reading: the cached frames are the feed's, not the pipeline's
    marks = {}
    for n, (t, can_id, data, extended) in enumerate(drives.stream(total), 1):
        on_frame(t, can_id, data, extended, False, False, t)
        if n in (EARLY, total):
            gc.collect()
            marks[n] = rss_kib()
    growth_mb = (marks[total] - marks[EARLY]) / 1024
    figures = {"frames": total, f"rss_after_{EARLY}_kib": marks[EARLY], f"rss_after_{total}_kib": marks[total],
               "growth_mb": round(growth_mb, 2), "events": sum(events.values()),
               "steps_judged": sum(d.steps_judged for d in engine.drives())}
    return result("memory", figures, f"RSS growth from {EARLY:.0e} to {total:.0e} frames < {TARGET_GROWTH_MB:g} MB",
                  growth_mb < TARGET_GROWTH_MB, quick)
