"""Seconds from process start to READY=1: ``dcdiag-daemon --bus ... --interface virtual`` under a notify socket.

The daemon is started as systemd starts it, as a new process with
``NOTIFY_SOCKET`` set; the clock runs from just before the process is
spawned to the datagram holding ``READY=1``.  The median of several starts.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dcdiag_daemon.codec import SHIPPED_DRIVES

from .common import result

TARGET_SECONDS = 1.0


def daemon_command() -> list[str]:
    script = Path(sys.executable).with_name("dcdiag-daemon")
    return [str(script)] if script.exists() else [sys.executable, "-m", "dcdiag_daemon"]


def start_once(folder: Path, n: int) -> float:
    path = folder / f"notify-{n}.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(30.0)
        env = {**os.environ, "NOTIFY_SOCKET": str(path)}
        env.pop("WATCHDOG_USEC", None)
        command = daemon_command() + ["--bus", f"bench-startup-{n}", "--interface", "virtual",
                                      "--profiles", str(SHIPPED_DRIVES), "--no-tui", "--state-dir", str(folder)]
        start = time.perf_counter()
        process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while True:
                message = sock.recv(4096).decode()
                if "READY=1" in message.split("\n"):
                    return time.perf_counter() - start
        finally:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=10)


def run(quick: bool) -> dict:
    folder = Path(tempfile.mkdtemp(prefix="dcdiag-bench-startup-"))
    try:
        start_once(folder, 0)  # warms the file cache and the bytecode caches, as any start after the first
        times = [start_once(folder, n) for n in range(1, 4 if quick else 8)]
    finally:
        shutil.rmtree(folder)
    median = statistics.median(times)
    figures = {"starts": len(times), "median_s": round(median, 3), "min_s": round(min(times), 3),
               "max_s": round(max(times), 3), "command": " ".join(Path(daemon_command()[0]).name.split())}
    return result("startup", figures, f"READY=1 within {TARGET_SECONDS:g} s of process start (median)",
                  median < TARGET_SECONDS, quick)
