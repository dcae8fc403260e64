"""What every benchmark shares: its result line, timing, the machine's load."""

from __future__ import annotations

import os
import time


def result(name: str, figures: dict, target: str, passed: bool, quick: bool) -> dict:
    """One benchmark's JSON line: its figures, the target in words, and whether it was met."""
    return {"name": name, "figures": figures, "target": target, "pass": bool(passed), "quick": quick,
            "load_1min": os.getloadavg()[0]}


def rate(count: int, seconds: float) -> float:
    return count / seconds if seconds > 0 else float("inf")


class Stopwatch:
    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start
