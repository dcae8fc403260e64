"""``dcdiag-daemon figure1 PROFILE``: the paper's Figure 1 from a profile.

The measured speed omega^(k) is held at the profile's nominal speed while the
planned speed ramps as omega*(k+1) = 50 t rad/s; det A~ falls linearly and
crosses zero near twice the nominal speed.
"""

from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

from ..core.model_arrays import det_state_matrix_array, det_state_matrix_squared
from ..core.profile import DriveProfile
from ..exitcodes import EXIT_FAILURE, EXIT_OK
from ..profiles import load_profile
from . import add_command

RAMP_RATE = 50.0  # rad/s per second, as in the paper's Figure 1
SPAN = 2.5  # ramp until 2.5 x nominal speed, past the zero crossing at ~2 x


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "figure1", _do_figure1, "reproduce the paper's Figure 1 for a profile",
        "det A~ and det(A~ A~) against the planned speed w*(k+1) = 50 t rad/s, "
        "with the measured speed held at the profile's nominal speed.")
    parser.add_argument("profile", metavar="PROFILE", help="drive profile (.yaml)")
    parser.add_argument("--csv", required=True, metavar="FILE", help="write time,w_planned,det_A,det_AA here")
    parser.add_argument("--out", metavar="FILE.png", help="also plot both curves (needs matplotlib)")


def figure1_curves(profile: DriveProfile) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(time, w_planned, det A~, det A~A~) sampled at the profile's step."""
    steps = int(round(SPAN * profile.nominal_speed / RAMP_RATE / profile.step)) + 1
    time = np.arange(steps) * profile.step
    w_planned = RAMP_RATE * time
    det_a = det_state_matrix_array(profile.motor, profile.step, profile.nominal_speed, w_planned)
    return time, w_planned, det_a, det_state_matrix_squared(det_a)


def zero_crossing(w_planned: np.ndarray, det_a: np.ndarray) -> float:
    """The planned speed where det A~ first changes sign, linearly interpolated."""
    sign_change = np.flatnonzero(np.diff(np.signbit(det_a)))
    if sign_change.size == 0:
        return float("nan")
    i = sign_change[0]
    return float(w_planned[i] - det_a[i] * (w_planned[i + 1] - w_planned[i]) / (det_a[i + 1] - det_a[i]))


def _plot(path: str, profile: DriveProfile, w_planned, det_a, det_aa, crossing: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(w_planned, det_a, label="det A~")
    ax.plot(w_planned, det_aa, label="det(A~ A~)")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.axvline(crossing, color="red", ls="--", lw=0.8, label=f"det A~ = 0 at {crossing:.1f} rad/s")
    ax.set_xlabel("planned speed w*(k+1) = 50 t, rad/s")
    ax.set_ylabel("determinant")
    ax.set_title(f"{profile.name}: measured speed held at {profile.nominal_speed:g} rad/s, "
                 f"T = {profile.step * 1e3:g} ms")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _do_figure1(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    time, w_planned, det_a, det_aa = figure1_curves(profile)
    crossing = zero_crossing(w_planned, det_a)
    try:
        with open(args.csv, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(["time", "w_planned", "det_A", "det_AA"])
            writer.writerows(zip(*(np.round(a, 12).tolist() for a in (time, w_planned, det_a, det_aa))))
        if args.out:
            try:
                _plot(args.out, profile, w_planned, det_a, det_aa, crossing)
            except ImportError:
                print("error: --out needs matplotlib: pip install 'dcdiag-daemon[plot]'", file=sys.stderr)
                return EXIT_FAILURE
    except OSError as err:
        print(f"error: cannot write {err.filename}: {err.strerror}", file=sys.stderr)
        return EXIT_FAILURE
    print(f"{profile.name}: det A~ crosses zero at w*(k+1) = {crossing:.1f} rad/s, "
          f"{crossing / profile.nominal_speed:.3f} x the nominal {profile.nominal_speed:g} rad/s")
    return EXIT_OK
