"""``dcdiag-daemon faults [--state-dir D] [--trends] [--json]``: the fault history, one raise a line.

The drive controller's fault buffer, for the gateway: read from the
history file the daemon keeps (``history.jsonl`` and its rotated files),
each raise with its metric, the cause where the detectors named one, when
it cleared, and its freeze-frame file.  ``--trends``: the trend records
instead (``trends.jsonl`` and its rotated files), each drive's drift at the
daemon's ``--trend-interval``, which are no faults.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import UsageError
from ..exitcodes import EXIT_OK
from ..history import CLEAR, HISTORY_FILENAME, RAISE, TRENDS_FILENAME, FaultHistory, HistoryRecord, state_directory
from ..status import DRIFT_PARAMETERS, drift_percent
from . import add_command

ALL = 10**9  # records read back: the history is bounded on disk, so all of it
COLUMNS = ("time", "drive", "fault", "metric", "cause", "cleared", "freeze")
TREND_COLUMNS = ("time", "drive", *(f"{name} %" for name in DRIFT_PARAMETERS))


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "faults", _do_faults, "list the fault history",
        "List the faults the daemon raised, oldest first: time (UTC), drive, fault, metric, "
        "cause where the detectors name one, when it cleared, and its freeze-frame file; with --trends, "
        "each drive's drift instead (R, kE, J against its profile, recorded every --trend-interval).")
    parser.add_argument("--state-dir", metavar="DIR",
                        help="the daemon's state directory (default: $STATE_DIRECTORY, else /var/lib/dcdiag-daemon)")
    parser.add_argument("--trends", action="store_true",
                        help="list the trend records (time, drive, R, kE, J in %% against the profile) instead")
    parser.add_argument("--json", action="store_true", help="a JSON array of the faults (or trends) instead of a table")


def fault_list(records: list[HistoryRecord], directory: Path) -> list[dict]:
    """Each raise, oldest first, with the time of the clear that ended it (None while active)."""
    faults: list[dict] = []
    active: dict[tuple[str, str], dict] = {}
    for r in records:
        key = (r.drive, r.fault)
        if r.action == RAISE:
            fault = {"time": r.timestamp, "drive": r.drive, "node_id": r.node_id, "fault": r.fault,
                     "metric": r.metric, "cause": r.cause, "cleared": None, "freeze": r.freeze,
                     "freeze_kept": r.freeze is not None and (directory / r.freeze).is_file(),
                     "message": r.message}
            faults.append(fault)
            active[key] = fault
        elif r.action == CLEAR and key in active:
            active.pop(key)["cleared"] = r.timestamp
    return faults


def trend_list(records: list[HistoryRecord]) -> list[dict]:
    """Each trend record, oldest first."""
    return [{"time": r.timestamp, "drive": r.drive, "node_id": r.node_id, "drift": r.drift, "message": r.message}
            for r in records]


def table(faults: list[dict]) -> list[str]:
    """Aligned columns; a freeze file not on disk (removed by the bounds, or refused by a full disk) is marked so."""
    rows = [COLUMNS]
    for f in faults:
        freeze = f["freeze"] or "-"
        if f["freeze"] and not f["freeze_kept"]:
            freeze += " (not on disk)"
        rows.append((f["time"], f["drive"], f["fault"], "-" if f["metric"] is None else f"{f['metric']:.4g}",
                     f["cause"] or "-", f["cleared"] or "active", freeze))
    return aligned(rows)


def trend_table(trends: list[dict]) -> list[str]:
    """Aligned columns of the drift in %; ``-`` for a parameter whose fit had no level at the time."""
    rows = [TREND_COLUMNS]
    for t in trends:
        rows.append((t["time"], t["drive"], *(drift_percent(t["drift"][name]) if name in t["drift"] else "-"
                                              for name in DRIFT_PARAMETERS)))
    return aligned(rows)


def aligned(rows: list[tuple[str, ...]]) -> list[str]:
    """Each column as wide as its widest cell, two spaces between; the last one not padded."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)) + "  " + row[-1] for row in rows]


def _do_faults(args: argparse.Namespace) -> int:
    directory = Path(args.state_dir) if args.state_dir else state_directory()
    if not directory.is_dir():
        raise UsageError(f"{directory}: no such directory (the daemon's state directory: give --state-dir DIR)")
    history = FaultHistory(directory, filename=TRENDS_FILENAME if args.trends else HISTORY_FILENAME)
    records = history.recent(ALL)
    if history.skipped_lines:
        print(f"note: {history.skipped_lines} unreadable line(s) in {history.path}* skipped", file=sys.stderr)
    listed, lines, what = ((trend_list(records), trend_table, "trend") if args.trends
                           else (fault_list(records, directory), table, "fault"))
    if args.json:
        print(json.dumps(listed, indent=2, allow_nan=False))
    elif listed:
        print("\n".join(lines(listed)))
    else:
        print(f"no {what} recorded in {history.path}")
    return EXIT_OK
