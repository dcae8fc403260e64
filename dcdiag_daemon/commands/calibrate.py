"""``dcdiag-daemon calibrate PROFILE``: choose gamma by simulation and tabulate what eq. 19 detects.

Serviceable drives (parameters within tolerance) and faulty ones (the
catalogue's faults at graded severities) are simulated along the profile's
trajectory and judged as the live daemon judges; gamma is placed between the
two (``core.calibration``).  ``--write`` puts gamma into the profile, editing
its ``gamma:`` line in place so that the file keeps its comments and layout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import textwrap
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..core.calibration import DEFAULT_DURATION, DEFAULT_RUNS, Calibration, calibrate, split_runs
from ..core.fault_cases import default_fault_cases
from ..core.gamma_placement import DEFAULT_MARGIN, GAMMA_DIGITS, CalibrationError
from ..core.profile import Tolerances
from ..errors import UsageError
from ..exitcodes import EXIT_FAILURE, EXIT_OK
from ..parallel import default_workers, process_pool
from ..profile_edit import rewrite_value, write_checked
from ..profiles import load_profile
from . import add_command

COMMENT_MARKERS = ("# Provisional", "# Chosen by `dcdiag-daemon calibrate`")
"""A comment block right above ``gamma:`` that starts so is ours to replace on ``--write``."""
COMMENT_WIDTH = 96


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "calibrate", _do_calibrate, "choose gamma by simulating serviceable and faulty drives",
        "Simulate serviceable drives (parameters within tolerance bands) and faulty ones (the fault "
        "catalogue at graded severities, each from a random time) along the profile's trajectory, judge every "
        "run as the daemon judges it (eq. 19, debounce), place gamma between the two and print the detection "
        "table at that gamma.")
    parser.add_argument("profile", metavar="PROFILE", help="drive profile (.yaml)")
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS, metavar="N",
                        help=f"runs in all, half serviceable, half spread over the fault cases (default {DEFAULT_RUNS})")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of every draw (default 0)")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION, metavar="SECONDS",
                        help=f"length of each run (default {DEFAULT_DURATION:g} s)")
    parser.add_argument("--margin", type=float, default=DEFAULT_MARGIN, metavar="M",
                        help="gamma lies this share of it below the least c_run of the serviceable runs "
                        f"(default {DEFAULT_MARGIN:g})")
    parser.add_argument("--false-alarm-rate", type=float, metavar="R",
                        help="instead: let this share of the serviceable runs raise (0 <= R < 1)")
    parser.add_argument("--workers", type=int, metavar="N", help="processes (default: the CPUs)")
    parser.add_argument("--write", action="store_true", help="write gamma into the profile, with a comment")
    parser.add_argument("--report", metavar="FILE.json", help="write the whole calibration as JSON")
    parser.add_argument("--plot", metavar="FILE.png", help="plot the two c_run distributions (needs matplotlib)")
    parser.add_argument("--markdown", action="store_true", help="print the detection table as Markdown")


# ---------------------------------------------------------------------------
# Text


def _seconds(value: float) -> str:
    if math.isnan(value):
        return "-"
    return f"{value * 1e3:.0f} ms" if value < 1.0 else f"{value:.2f} s"


def _c(value: float) -> str:
    if value == -math.inf:
        return "-inf"
    if value == math.inf:
        return "inf"
    return f"{value:.3g}"


def header_lines(cal: Calibration) -> list[str]:
    hours = cal.healthy_runs * cal.duration / 3600.0
    return [
        f"{cal.profile} ({cal.source}): gamma = {cal.gamma:g} (was {cal.previous_gamma:g})",
        f"  chosen as {how_chosen(cal)}",
        f"  gamma is the eq. 19 value at w*/w^ = {cal.gamma_ratio:.3f}; serviceable runs reach "
        f"{cal.bound_ratio:.3f} (c_run {cal.bound:.4g})",
        f"  false alarms at gamma: {cal.false_alarms} of {cal.healthy_runs} serviceable runs "
        f"({hours:.3g} h of operation)",
    ]


def table_rows(cal: Calibration) -> list[list[str]]:
    rows = []
    for r in cal.rows:
        cells = [r.name, str(r.runs), f"{r.detected}", f"{100 * r.rate:.0f} %", _seconds(r.median_time),
                 _seconds(r.worst_time), _c(r.c_median)]
        if r.raised_before_onset:
            cells[2] += f" ({r.raised_before_onset} early)"
        rows.append(cells)
    return rows


TABLE_HEADER = ["fault", "runs", "detected", "rate", "median time", "worst time", "median c_run"]


def text_table(cal: Calibration) -> list[str]:
    rows = [TABLE_HEADER] + table_rows(cal)
    widths = [max(len(r[i]) for r in rows) for i in range(len(TABLE_HEADER))]
    lines = []
    for n, r in enumerate(rows):
        cells = [r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]
        lines.append("  " + "  ".join(cells).rstrip())
        if n == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    return lines


def markdown_table(cal: Calibration) -> list[str]:
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + "---|" * len(TABLE_HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(cal)]
    return lines


def footer_line(cal: Calibration, seconds: float, workers: int) -> str:
    steps = cal.runs * int(round(cal.duration / cal.criterion.step))
    return (f"  {cal.runs} runs x {cal.duration:g} s ({steps:.3g} steps) in {seconds:.1f} s "
            f"on {workers} worker{'s' if workers != 1 else ''}")


# ---------------------------------------------------------------------------
# --report


def how_chosen(cal: Calibration) -> str:
    """How gamma was placed, in a sentence for the header, the report and the profile's comment."""
    if cal.false_alarm_rate is None or cal.bound == float(np.min(cal.healthy_c)):
        rule = (f"the least c_run of {cal.healthy_runs} serviceable runs ({cal.bound:.4g}) "
                f"less a {100 * cal.margin:g} % margin")
    else:
        rule = (f"a false-alarm rate of {cal.false_alarm_rate:g} over {cal.healthy_runs} serviceable runs "
                f"(bound {cal.bound:.4g})")
    return f"{rule}; {cal.duration:g} s runs, seed {cal.seed}"


def report_json(cal: Calibration) -> dict:
    """The whole calibration as JSON-ready data (``--report``): inf and -inf as strings, nan as null."""
    per_case = [
        {"fault": r.name, "kind": r.kind, "severity": r.severity, "runs": r.runs, "detected": r.detected,
         "detection_rate": r.rate, "median_time_to_detect": _json(r.median_time),
         "worst_time_to_detect": _json(r.worst_time), "raised_before_onset": r.raised_before_onset,
         "median_c_run": _json(r.c_median)}
        for r in cal.rows
    ]
    return {
        "profile": cal.profile, "source": cal.source, "seed": cal.seed, "duration": cal.duration,
        "runs": cal.runs, "healthy_runs": cal.healthy_runs, "faulty_runs": cal.faulty_runs,
        "margin": cal.margin, "false_alarm_rate_target": cal.false_alarm_rate,
        "tolerances": describe_tolerances(cal.tolerances),
        "decision": asdict(cal.decision),
        "gamma": cal.gamma, "gamma_ratio": _json(cal.gamma_ratio), "bound": _json(cal.bound),
        "bound_ratio": _json(cal.bound_ratio), "previous_gamma": cal.previous_gamma,
        "how_chosen": how_chosen(cal),
        "false_alarms": cal.false_alarms,
        "healthy": {"c_run_min": _json(float(np.min(cal.healthy_c))),
                    "c_run_median": _json(float(np.median(cal.healthy_c))),
                    "stalled_steps": cal.healthy_stalled, "judged_steps": cal.healthy_judged,
                    "c_run": [_json(x) for x in cal.healthy_c.tolist()]},
        "faults": per_case,
        "faulty_c_run": [[int(k), _json(x)] for k, x in zip(cal.faulty_case.tolist(), cal.faulty_c.tolist())],
    }


def _json(value):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return "-inf" if value < 0 else "inf"
    return value


def describe_tolerances(t: Tolerances) -> dict:
    """The bands as the report prints them."""
    return {
        "R": f"x{t.R[0]:g}..x{t.R[1]:g}, times 1 + {t.copper_tempco * 100:g} %/K x 0..{t.warm_up:g} K",
        "L": f"x{t.L[0]:g}..x{t.L[1]:g}",
        "kE = kM": f"x{t.k[0]:g}..x{t.k[1]:g} (one draw)",
        "J": f"x{t.J[0]:g}..x{t.J[1]:g}",
        "kfr": f"x{t.kfr[0]:g}..x{t.kfr[1]:g} (log-uniform)",
    }


# ---------------------------------------------------------------------------
# --write


def gamma_comment(cal: Calibration) -> list[str]:
    text = (f"Chosen by `dcdiag-daemon calibrate`: {how_chosen(cal)}; the eq. 19 value at "
            f"w*/w^ = {cal.gamma_ratio:.3f}. See docs/detection.md.")
    return ["# " + line for line in textwrap.wrap(text, COMMENT_WIDTH - 2)]


def rewrite_gamma(text: str, gamma: float, comment: list[str]) -> str:
    """``text`` with the value of criterion.gamma replaced and ``comment`` above it (``profile_edit``)."""
    return rewrite_value(text, "criterion", "gamma", f"{gamma:.{GAMMA_DIGITS}g}", comment, COMMENT_MARKERS)


def write_gamma(path: str | Path, cal: Calibration) -> None:
    """Write gamma into the profile file and check that it reads back with only gamma changed."""
    write_checked(path, lambda text: rewrite_gamma(text, cal.gamma, gamma_comment(cal)),
                  lambda old: replace(old, gamma=cal.gamma), "gamma")


# ---------------------------------------------------------------------------
# --plot


def plot(path: str, cal: Calibration) -> None:
    """Histograms of the serviceable and the faulty c_run on a symlog scale, stalled (-inf) apart, gamma marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    healthy, faulty = cal.healthy_c, cal.faulty_c
    finite = np.concatenate((healthy[np.isfinite(healthy)], faulty[np.isfinite(faulty)], [cal.gamma, cal.bound]))
    linthresh = 1e-2
    def forward(x):
        return np.sign(x) * np.log10(1.0 + np.abs(x) / linthresh)
    def inverse(y):
        return np.sign(y) * linthresh * (10.0 ** np.abs(y) - 1.0)
    low, high = forward(finite.min()), forward(finite.max())
    span = max(high - low, 1e-6)
    edges = inverse(np.linspace(low - 0.02 * span, high + 0.02 * span, 81))
    fig = plt.figure(figsize=(9, 7))
    grid = fig.add_gridspec(2, 2, width_ratios=[1, 8], height_ratios=[3, 2])
    ax_inf = fig.add_subplot(grid[0, 0])
    ax = fig.add_subplot(grid[0, 1], sharey=ax_inf)
    zoom = fig.add_subplot(grid[1, :])
    kinds = (("serviceable runs", healthy, "tab:green"), ("faulty runs (all cases)", faulty, "tab:red"))
    # the zoom: from below gamma to the top of the serviceable runs, linear
    top = float(np.quantile(healthy[np.isfinite(healthy)], 0.999)) if np.isfinite(healthy).any() else cal.bound
    gap = max(top - cal.gamma, 1e-9)
    zoom_edges = np.linspace(cal.gamma - gap, top + 0.1 * gap, 121)
    for i, (label, c, colour) in enumerate(kinds):
        ax.hist(c[np.isfinite(c)], bins=edges, histtype="stepfilled", alpha=0.45, color=colour,
                label=f"{label}: {c.size}")
        zoom.hist(np.clip(c[np.isfinite(c) | np.isneginf(c)], zoom_edges[0], zoom_edges[-1]), bins=zoom_edges,
                  histtype="stepfilled", alpha=0.45, color=colour)
        ax_inf.bar([i], [int(np.isneginf(c).sum())], color=colour, alpha=0.6)
    ax.set_xscale("symlog", linthresh=linthresh)
    ax.set_yscale("log")
    for axis in (ax, zoom):
        axis.axvline(cal.gamma, color="black", lw=1.2, label=f"gamma = {cal.gamma:g}")
        axis.axvline(cal.bound, color="tab:green", lw=0.8, ls="--",
                     label=f"least serviceable c_run = {cal.bound:.4g}")
    ax.set_xlabel("c_run: the least gamma at which the run raises (eq. 19 value, symlog)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{cal.profile}: {cal.healthy_runs} serviceable, {cal.faulty_runs} faulty runs over {len(cal.rows)} cases "
                 f"of {cal.duration:g} s, seed {cal.seed}", fontsize=10)
    ax_inf.set_xticks([0, 1], ["serv.", "faulty"], fontsize=8)
    ax_inf.set_xlabel("-inf\n(stalled)")
    ax_inf.set_ylabel("runs")
    zoom.set_yscale("log")
    zoom.set_xlabel("c_run near gamma (linear; the leftmost bin holds every faulty run below it)")
    zoom.set_ylabel("runs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------


def _do_calibrate(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    try:
        split_runs(args.runs, len(default_fault_cases(profile)))
    except ValueError as err:
        raise UsageError(f"--runs: {err}") from None
    if not args.duration > 0:
        raise UsageError(f"--duration must be positive, got {args.duration:g}")
    if args.false_alarm_rate is not None and not 0.0 <= args.false_alarm_rate < 1.0:
        raise UsageError(f"--false-alarm-rate must be in [0, 1), got {args.false_alarm_rate:g}")
    if not args.margin >= 0.0:
        raise UsageError(f"--margin must be >= 0, got {args.margin:g}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    workers = args.workers or default_workers()
    show = sys.stderr.isatty()
    progress = Progress(TextColumn(f"calibrating {profile.name}"), BarColumn(),
                        TextColumn("{task.percentage:>3.0f} %"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=Console(stderr=True), transient=True, disable=not show, auto_refresh=False)
    try:
        with progress:
            task = progress.add_task("calibrate", total=1.0)

            def advance(done: int, total: int) -> None:
                progress.update(task, completed=done, total=total, refresh=True)

            started = time.perf_counter()
            cal = calibrate(profile, runs=args.runs, seed=args.seed, duration=args.duration, margin=args.margin,
                            false_alarm_rate=args.false_alarm_rate,
                            run_batches=process_pool(workers),
                            progress=advance if show else None)
            seconds = time.perf_counter() - started
    except CalibrationError as err:
        raise CalibrationError(f"{profile.source}: {err}") from None
    out = header_lines(cal) + (markdown_table(cal) if args.markdown else text_table(cal))
    out.append(footer_line(cal, seconds, workers))
    print("\n".join(out))
    status = EXIT_OK
    try:
        if args.report:
            report = {**report_json(cal), "seconds": seconds, "workers": workers}
            Path(args.report).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
        if args.write:
            write_gamma(args.profile, cal)
            print(f"wrote gamma = {cal.gamma:g} into {args.profile}")
        if args.plot:
            try:
                plot(args.plot, cal)
            except ImportError:
                print("error: --plot needs matplotlib: pip install 'dcdiag-daemon[plot]'", file=sys.stderr)
                status = EXIT_FAILURE
    except OSError as err:
        print(f"error: cannot write {err.filename}: {err.strerror}", file=sys.stderr)
        return EXIT_FAILURE
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILURE
    return status
