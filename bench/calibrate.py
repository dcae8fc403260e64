"""Seconds for 10^7 simulated steps: ``core.calibration.calibrate`` as ``dcdiag-daemon calibrate`` runs it.

1000 runs of 10 s at 1 ms of the x-axis example (the command's defaults),
on the process pool the command uses (one worker per CPU).  With ``--quick``
1000 runs of 1 s, and the time scaled to 10^7 steps: the same batches of
runs, each batch simulated for a tenth of the steps.
"""

from __future__ import annotations

from dcdiag_daemon.codec import SHIPPED_DRIVES
from dcdiag_daemon.core.calibration import calibrate
from dcdiag_daemon.parallel import default_workers, process_pool
from dcdiag_daemon.profiles import load_profile

from .common import Stopwatch, result

STEPS = 10**7
TARGET_SECONDS = 60.0
DURATION = 10.0


def run(quick: bool) -> dict:
    profile = load_profile(SHIPPED_DRIVES / "x-axis.yaml")
    runs = 1000
    duration = DURATION / 10 if quick else DURATION
    workers = default_workers()
    done = [0]

    def progress(steps: int, total: int) -> None:
        done[0] = steps

    with Stopwatch() as watch:
        calibration = calibrate(profile, runs=runs, duration=duration, run_batches=process_pool(workers),
                                progress=progress)
    steps = done[0]
    per_1e7 = watch.seconds * STEPS / steps
    figures = {"profile": profile.name, "runs": runs, "run_seconds": duration, "steps": steps, "workers": workers,
               "seconds": round(watch.seconds, 2), "seconds_per_1e7_steps": round(per_1e7, 1),
               "steps_per_s": round(steps / watch.seconds), "gamma": calibration.gamma}
    return result("calibrate", figures, f"10^7 simulated steps in < {TARGET_SECONDS:g} s",
                  per_1e7 < TARGET_SECONDS, quick)
