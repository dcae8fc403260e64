"""Resident memory after 10^5 and after 10^7 frames through the daemon's pipeline, fed in process.

VmRSS from /proc/self/status, in a process of its own (the benchmark runner
starts one per benchmark).  The frames are made as they are fed, from the
cached block (``drives.stream``), so that the feed itself holds nothing.
With ``--quick``: after 10^5 and after 10^6 frames.
"""

from __future__ import annotations

import gc
import os
import tempfile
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


def run(quick: bool, freeze: bool = False) -> dict:
    """``freeze``: in a fault storm (``drives.storm``: a raise every 3 s), keeping freeze frames in a
    temporary folder within the daemon's default bounds, the engine ticked at every frame as replay does."""
    total = 10**6 if quick else 10**7
    with tempfile.TemporaryDirectory() as folder:
        engine = drives.engine(drives.eight_drives(), freeze_dir=folder if freeze else None)
        on_frame, tick = engine.on_frame, engine.tick
        events = Counter()  # by kind and raise or clear: constant memory
        engine.observers.append(Callbacks(on_fault=lambda drive, event, now: events.update(
            ((event.kind.label, event.transition.value),))))
        drives.block()  # loaded before the first reading: the cached frames are the feed's, not the pipeline's
        marks = {}
        frames = drives.storm(drives.stream(total)) if freeze else drives.stream(total)
        n = 0
        for n, (t, can_id, data, extended) in enumerate(frames, 1):
            on_frame(t, can_id, data, extended, False, False, t)
            if freeze:
                tick(t, t)
            if n == EARLY:
                gc.collect()
                marks[EARLY] = rss_kib()
        engine.close()
        gc.collect()
        marks[total] = rss_kib()
        store = engine.freeze.store if engine.freeze else None
        figures = {"frames": n, f"rss_after_{EARLY}_kib": marks[EARLY], f"rss_after_{total}_kib": marks[total],
                   "growth_mb": round((marks[total] - marks[EARLY]) / 1024, 2), "events": sum(events.values()),
                   "raises_by_kind": {kind: n for (kind, transition), n in events.items() if transition == "raise"},
                   "steps_judged": sum(d.steps_judged for d in engine.drives())}
        if store is not None:
            figures.update({"freeze_files_written": store.written, "freeze_files_removed": store.removed,
                            "freeze_files_kept": len(store.files), "freeze_dropped": store.dropped,
                            "freeze_mb_kept": round(sum(os.path.getsize(os.path.join(folder, f))
                                                        for f in store.files) / 1e6, 1)})
    growth_mb = figures["growth_mb"]
    storm = " in a fault storm with freeze frames" if freeze else ""
    return result("memory", figures, f"RSS growth from {EARLY:.0e} to {total:.0e} frames{storm} < "
                  f"{TARGET_GROWTH_MB:g} MB", growth_mb < TARGET_GROWTH_MB, quick)
