"""Calibration batches on several processes: the shell's side of ``core.calibration_runs``.

The core simulates one batch at a time and never starts a process; this
module hands it a ``run_batches`` that spreads the batches over a process
pool and relays each worker's progress through a queue.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from .core.calibration_runs import Batch, RunResult, run_serially, simulate_batch

_progress_queue = None


def default_workers() -> int:
    """The CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def _init_worker(q) -> None:
    global _progress_queue
    _progress_queue = q


def _worker(batch: Batch) -> list[RunResult]:
    q = _progress_queue
    return simulate_batch(batch, (lambda steps: q.put(steps)) if q is not None else None)


def process_pool(workers: int):
    """A ``run_batches`` for ``core.calibration.calibrate`` on ``workers`` processes (1: this one)."""

    def run_batches(batches: list[Batch], progress: Callable[[int], None] | None) -> list[RunResult]:
        if workers <= 1 or len(batches) <= 1:
            return run_serially(batches, progress)
        # fork is quick and needs no importable __main__, but forking a process that runs threads is not safe
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1 \
            else "spawn"
        context = multiprocessing.get_context(method)
        q = context.Queue() if progress is not None else None
        with ProcessPoolExecutor(max_workers=min(workers, len(batches)), mp_context=context,
                                 initializer=_init_worker, initargs=(q,)) as pool:
            futures = [pool.submit(_worker, b) for b in batches]
            pending = set(futures)
            while pending:
                _, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while q is not None:
                    try:
                        progress(q.get_nowait())
                    except queue.Empty:
                        break
            results = []
            for f in futures:
                results.extend(f.result())
        return results

    return run_batches
