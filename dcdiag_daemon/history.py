"""Fault history that survives restarts, ``kill -9`` and power loss.

Every raise and clear of a fault is appended as one JSON line to
``history.jsonl`` in the state directory, then flushed and ``os.fsync``-ed
before ``FaultHistory.append`` returns. When the file would grow past
``max_bytes`` it is rotated: ``history.jsonl`` becomes ``history.jsonl.1``,
``.1`` becomes ``.2``, ... and the oldest beyond ``backups`` is deleted.
At the daemon's trend interval each drive's trend (its drift against its
profile) is appended the same way to ``trends.jsonl`` beside it, a
``FaultHistory`` of that file name with its own rotation: however many
trends there are, they never rotate a raise out of ``history.jsonl``.
Each file holds its own actions only (``FILE_ACTIONS``).

At start-up ``FaultHistory.recent`` reads the last events back across
the rotated files, and ``FaultHistory.active`` the faults raised and not
cleared since, which a restarted daemon carries over. A line cut short by a crash mid-write (or zero-filled by
the file system after a power loss) is skipped and counted, never fatal; the
next append first ends such a torn line so it cannot swallow a good record.
So is a line of an action its file does not hold (a trend in ``history.jsonl``).

Three records as the daemon writes them (the raise and the clear from
``--demo`` in ``history.jsonl``, a trend in ``trends.jsonl``; one line each,
broken here)::

    {"timestamp":"2026-12-15T21:45:32.486Z","drive":"y-axis","node_id":2,"fault":"unidentifiable",
     "action":"raise","metric":-1.298921498492561,
     "message":"RAISE y-axis (node 2) unidentifiable: eq. 19 value -1.299 <= gamma 0.515","cause":null,
     "freeze":"freeze/20261215T214532.485Z_y-axis_unidentifiable.log"}
    {"timestamp":"2026-12-15T21:45:33.738Z","drive":"y-axis","node_id":2,"fault":"unidentifiable",
     "action":"clear","metric":0.7438648331663689,"message":"CLEAR y-axis (node 2) unidentifiable",
     "cause":null,"freeze":null}
    {"timestamp":"2026-12-15T21:55:32.491Z","drive":"x-axis","node_id":1,"fault":"trend","action":"trend",
     "metric":null,"message":"TREND x-axis (node 1): R +3.1 %, kE -0.4 %, J +1.2 %","cause":null,"freeze":null,
     "drift":{"R":0.031,"kE":-0.004,"J":0.012}}

``fault`` is a ``FaultKind`` label (``unidentifiable``, ``measuring_system``,
``limit_exceeded``, ``no_data``, ``bus``, ...; the bus's own fault, bus-off,
is recorded under the interface's name, ``can0``, and node id 0); ``metric`` is the value of the step
that decided the event (for ``unidentifiable`` its eq. 19 value; null where
that is -inf, a stalled drive); ``message`` is the line the journal shows;
``drift`` is the drive's R, kE and J against its profile at the event
(``{"R": 0.121, "kE": -0.002, "J": 0.03}``), those the online estimates
know; ``cause``, ``freeze`` and ``drift`` may be missing (lines
written before they were).  A ``trend`` record is no fault's: its
``fault`` is ``trend``, its ``metric`` null, and its ``drift`` is what it
is about, never empty.
The caller supplies the wall-clock timestamp; nothing here reads a clock.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_STATE_DIRECTORY = "/var/lib/dcdiag-daemon"
"""Where the history lives when ``$STATE_DIRECTORY`` is unset; the unit's
``StateDirectory=dcdiag-daemon`` gives the same path under systemd."""
HISTORY_FILENAME = "history.jsonl"
TRENDS_FILENAME = "trends.jsonl"
RAISE = "raise"
CLEAR = "clear"
TREND = "trend"
"""A drive's drift, recorded at an interval whether or not it faults: neither a raise nor a clear."""
ACTIONS = (RAISE, CLEAR, TREND)
FILE_ACTIONS = {HISTORY_FILENAME: (RAISE, CLEAR), TRENDS_FILENAME: (TREND,)}
"""The actions each file holds: the faults apart from the trends, which would otherwise rotate out the raise
of a fault still active (a wear fault stays raised for months) and a restart would forget it."""

def state_directory(environ: Mapping[str, str] = os.environ) -> Path:
    """The directory for the history: ``$STATE_DIRECTORY`` or the default.

    systemd sets ``$STATE_DIRECTORY`` from ``StateDirectory=``; with several
    directories it is a colon-separated list, of which the first is used.
    """
    value = environ.get("STATE_DIRECTORY", "")
    first = value.split(":", 1)[0]
    return Path(first) if first else Path(DEFAULT_STATE_DIRECTORY)


def utc_timestamp(when: datetime) -> str:
    """ISO 8601 UTC with milliseconds and ``Z``: ``2024-05-01T12:00:00.123Z``.

    ``when`` must be timezone-aware (e.g. ``datetime.now(timezone.utc)``).
    """
    if when.tzinfo is None or when.utcoffset() is None:
        raise ValueError(f"timestamp {when!r} has no time zone; pass an aware datetime")
    utc = when.astimezone(timezone.utc)
    return utc.strftime("%Y-%m-%dT%H:%M:%S.") + f"{utc.microsecond // 1000:03d}Z"


def _parse_utc(text: str) -> datetime:
    # Python 3.10's fromisoformat does not accept "Z".
    value = text[:-1] + "+00:00" if text.endswith("Z") else text
    parsed = datetime.fromisoformat(value)
    if parsed.utcoffset() != timezone.utc.utcoffset(None):
        raise ValueError(f"timestamp {text!r} is not UTC (no Z or +00:00 suffix)")
    return parsed


@dataclass(frozen=True)
class HistoryRecord:
    """One raise or clear of a fault on one drive, or the drive's trend.

    ``timestamp`` is the wall-clock time, ISO 8601 in UTC (``utc_timestamp``);
    ``drive`` and ``node_id`` are the profile's; ``fault`` is the fault kind's
    label, e.g. ``"unidentifiable"`` (``"trend"`` for a trend); ``action``
    is RAISE, CLEAR or TREND;
    ``metric`` is the value that decided it, or None (JSON has no NaN or
    infinity: a non-finite metric is stored, and read back, as None);
    ``message`` is free text for people; ``cause`` what the detectors name as
    the cause, where they name one; ``freeze`` the raise's freeze-frame file,
    relative to the state directory, where one is kept; ``drift`` the
    drive's parameters against its profile at the event (``status.drift_of``:
    ``{"R": 0.12}`` for R 12 % above the profile's), those known, or None;
    a TREND record's, what it records, is never None nor empty.
    """

    timestamp: str
    drive: str
    node_id: int
    fault: str
    action: str
    metric: float | None
    message: str
    cause: str | None = None
    freeze: str | None = None
    drift: dict[str, float] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.timestamp, str):
            raise TypeError(f"timestamp must be an ISO 8601 string, got {self.timestamp!r}")
        _parse_utc(self.timestamp)  # raises ValueError naming the bad value
        for name in ("drive", "fault", "message"):
            if not isinstance(getattr(self, name), str):
                raise TypeError(f"{name} must be a string, got {getattr(self, name)!r}")
        for name in ("cause", "freeze"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), str):
                raise TypeError(f"{name} must be a string or None, got {getattr(self, name)!r}")
        if self.drift is not None and not (isinstance(self.drift, dict) and all(
                isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for k, v in self.drift.items())):
            raise TypeError(f"drift must be None or names with finite numbers, got {self.drift!r}")
        if (isinstance(self.node_id, bool) or not isinstance(self.node_id, int)
                or self.node_id < 0):
            raise ValueError(f"node_id must be a non-negative integer, got {self.node_id!r}")
        if self.action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {self.action!r}")
        if self.action == TREND and not self.drift:
            raise ValueError(f"a trend record must carry a drift, got {self.drift!r}")
        if self.metric is not None:
            if isinstance(self.metric, bool) or not isinstance(self.metric, (int, float)):
                # numpy floats are float subclasses and pass.
                raise TypeError(f"metric must be a float or None, got {self.metric!r}")
            metric = float(self.metric)
            object.__setattr__(self, "metric", metric if math.isfinite(metric) else None)

    def to_json(self) -> str:
        """One line of JSON, no newline inside (strings are escaped)."""
        return json.dumps(asdict(self), ensure_ascii=False, allow_nan=False,
                          separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "HistoryRecord":
        """Rebuild from a parsed line; KeyError/TypeError/ValueError if invalid."""
        return cls(
            timestamp=data["timestamp"],
            drive=data["drive"],
            node_id=data["node_id"],
            fault=data["fault"],
            action=data["action"],
            metric=data["metric"],
            message=data["message"],
            cause=data.get("cause"),
            freeze=data.get("freeze"),
            drift=data.get("drift"),
        )


class FaultHistory:
    """Append-only, size-rotated, fsync-ed JSON-lines history in ``directory``.

    ``directory`` is created if missing (under systemd: ``$STATE_DIRECTORY``).
    ``filename`` is ``history.jsonl`` (the raises and clears) or
    ``trends.jsonl`` (the trends): a file holds its ``FILE_ACTIONS`` only.
    The current file is rotated before a write would make it larger than
    ``max_bytes``; one record larger than that still gets a file alone.
    ``backups`` rotated files are kept (``history.jsonl.1`` .. ``.N``); 0
    keeps only the current file.

    Not thread-safe: one writer (the daemon loop) per directory.
    """

    def __init__(self, directory: str | os.PathLike[str], *, max_bytes: int = 1024 * 1024,
                 backups: int = 5, filename: str = HISTORY_FILENAME) -> None:
        if max_bytes <= 0:
            raise ValueError(f"max_bytes must be positive, got {max_bytes}")
        if backups < 0:
            raise ValueError(f"backups must be >= 0, got {backups}")
        if filename not in FILE_ACTIONS:
            raise ValueError(f"filename must be one of {tuple(FILE_ACTIONS)}, got {filename!r}")
        self.directory = Path(directory)
        self.max_bytes = max_bytes
        self.backups = backups
        self.filename = filename
        self.actions = FILE_ACTIONS[filename]
        self.skipped_lines = 0  # lines skipped as unreadable by the last ``recent``
        self._fd: int | None = None
        self._size = 0

    # -- paths ---------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The current file, ``<directory>/history.jsonl`` (or ``trends.jsonl``)."""
        return self.directory / self.filename

    def paths(self) -> list[Path]:
        """All files that may hold events, newest first (existing or not)."""
        return [self.path] + [self.directory / f"{self.filename}.{i}"
                              for i in range(1, self.backups + 1)]

    # -- writing -------------------------------------------------------------

    def append(self, event: HistoryRecord) -> None:
        """Write ``event`` as one line and fsync it before returning.

        Raises OSError if the disk refuses (full, read-only): the caller
        decides whether that is fatal; ValueError for an action this file
        does not hold.
        """
        self._check_action(event)
        line = (event.to_json() + "\n").encode("utf-8")
        fd = self._open()
        if self._size > 0 and self._size + len(line) > self.max_bytes:
            self._rotate()
            fd = self._open()
        try:
            write_all(fd, line)
            os.fsync(fd)
        except OSError:
            # Part of the line may be on disk: reopen next time, which ends
            # a torn line before the next record.
            self.close()
            raise
        self._size += len(line)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "FaultHistory":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self) -> int:
        if self._fd is not None:
            return self._fd
        self.directory.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC,
                     0o640)
        try:
            size = os.fstat(fd).st_size
            if size > 0 and _last_byte(self.path) != b"\n":
                # A torn line from a crash: end it here, so it stays one bad
                # line (skipped on reading) and the next record starts clean.
                write_all(fd, b"\n")
                os.fsync(fd)
                size += 1
            if created:
                fsync_directory(self.directory)
        except BaseException:
            os.close(fd)
            raise
        self._fd, self._size = fd, size
        return fd

    def _rotate(self) -> None:
        self.close()
        files = self.paths()
        if self.backups == 0:
            os.unlink(files[0])
        else:
            oldest = files[-1]
            if oldest.exists():
                os.unlink(oldest)
            for newer, older in zip(reversed(files[:-1]), reversed(files[1:])):
                if newer.exists():
                    os.replace(newer, older)
        fsync_directory(self.directory)

    # -- reading -------------------------------------------------------------

    def recent(self, n: int) -> list[HistoryRecord]:
        """The last ``n`` events across the rotated files, oldest first.

        Unreadable lines (torn, zero-filled, not an event of this file) are skipped and
        counted in ``skipped_lines``; a missing file is no error, and a
        file that cannot be read (permissions, I/O error) is logged and
        skipped. Never raises OSError: safe to call at start-up.
        """
        self.skipped_lines = 0
        if n <= 0:
            return []
        newest_first: list[HistoryRecord] = []
        for path in self.paths():
            newest_first.extend(reversed(self._read(path)))
            if len(newest_first) >= n:
                break
        self._warn_skipped()
        return list(reversed(newest_first[:n]))

    def active(self) -> list[HistoryRecord]:
        """The raise of each fault not cleared since, per (drive, fault), oldest raise first.

        Read across all the rotated files, oldest first; a raise rotated out
        of the last file is forgotten.  Unreadable lines are skipped and
        counted as by :meth:`recent`.  Never raises OSError.
        """
        self.skipped_lines = 0
        raised: dict[tuple[str, str], HistoryRecord] = {}
        for path in reversed(self.paths()):
            for record in self._read(path):
                key = (record.drive, record.fault)
                if record.action == RAISE:
                    raised.setdefault(key, record)  # a second raise (an old daemon's reload) is no news
                else:
                    raised.pop(key, None)
        self._warn_skipped()
        return list(raised.values())

    def _read(self, path: Path) -> list[HistoryRecord]:
        """The readable records of one file, oldest first; none where it is missing or unreadable."""
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return []
        except OSError as err:
            # History is for people; an unreadable file must not stop
            # the daemon from starting. (append() will raise on its own.)
            log.warning("fault history: cannot read %s: %s", path, err)
            return []
        return self._parse(path, data)

    def _check_action(self, record: HistoryRecord) -> None:
        if record.action not in self.actions:
            raise ValueError(f"{self.filename} holds {self.actions} only, not {record.action!r}")

    def _warn_skipped(self) -> None:
        if self.skipped_lines:
            log.warning("fault history: skipped %d unreadable line(s) in %s",
                        self.skipped_lines, self.directory)

    def _parse(self, path: Path, data: bytes) -> list[HistoryRecord]:
        events = []
        for number, raw in enumerate(data.split(b"\n"), start=1):
            if not raw.strip(b" \t\r\0"):
                if raw:  # zero-filled or blank junk, not the empty tail
                    self.skipped_lines += 1
                continue
            try:
                record = HistoryRecord.from_dict(json.loads(raw.decode("utf-8")))
                self._check_action(record)  # a trend in history.jsonl is as unreadable there as a torn line
                events.append(record)
            except (ValueError, KeyError, TypeError, AttributeError) as err:
                # UnicodeDecodeError and JSONDecodeError are ValueErrors.
                self.skipped_lines += 1
                log.debug("%s:%d: skipped unreadable line: %s", path, number, err)
        return events


def write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _last_byte(path: Path) -> bytes:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1)


def fsync_directory(directory: Path) -> None:
    # Makes a created or renamed directory entry durable, not only the data.
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
