"""Resident memory after 10^5 and after 10^7 frames through the daemon's pipeline, fed in process.

VmRSS from /proc/self/status, in a process of its own (the benchmark runner
starts one per benchmark).  The frames are made as they are fed, from the
cached block (``drives.stream``), so that the feed itself holds nothing.
With ``--quick``: after 10^5 and after 10^6 frames.
"""

from __future__ import annotations

import gc

from dcdiag_daemon.pipeline import Pipeline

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
    pipeline = Pipeline(drives.eight_drives(), 0.0)
    on_frame = pipeline.on_frame
    drives.block()  # loaded before the first reading: the cached frames are the feed's, not the pipeline's
    marks = {}
    events = 0
    for n, (t, can_id, data, extended) in enumerate(drives.stream(total), 1):
        events += len(on_frame(can_id, data, t, is_extended=extended))
        if n in (EARLY, total):
            gc.collect()
            marks[n] = rss_kib()
    growth_mb = (marks[total] - marks[EARLY]) / 1024
    figures = {"frames": total, f"rss_after_{EARLY}_kib": marks[EARLY], f"rss_after_{total}_kib": marks[total],
               "growth_mb": round(growth_mb, 2), "events": events,
               "steps_judged": sum(d.diagnosis.steps_judged for d in pipeline.drives)}
    return result("memory", figures, f"RSS growth from {EARLY:.0e} to {total:.0e} frames < {TARGET_GROWTH_MB:g} MB",
                  growth_mb < TARGET_GROWTH_MB, quick)
