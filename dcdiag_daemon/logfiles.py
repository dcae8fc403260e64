"""Recorded logs: every format python-can reads, as frames, and where a damaged one broke.

candump ``.log`` is read by our own reader (candump.py: the format met most,
at millions of lines); every other format by python-can's ``LogReader``,
which picks its reader by suffix (``.asc``, ``.blf``, ``.csv``, ``.db``,
``.trc``, ``.mf4`` with asammdf; the text ones also gzipped as ``NAME.SUFFIX.gz``).
A log that cannot be read to its end raises ``DamagedLog`` naming the file,
where it broke and how many frames came before; the caller may judge those.
"""

from __future__ import annotations

import codecs
import os
from collections.abc import Iterator
from typing import Any

import can
import can.io.logger
import can.io.mf4
import can.io.player

from .candump import CandumpError, Frame, read_candump
from .errors import DataError, UsageError

READ_SUFFIXES = tuple(can.io.player.MESSAGE_READERS)
"""The formats python-can's LogReader reads (plugins included), by suffix."""
WRITE_SUFFIXES = tuple(s for s in can.io.logger.MESSAGE_WRITERS if s not in (".txt", ".db"))
"""The formats python-can's Logger writes, less .txt (a printout, which nothing reads back) and .db
(python-can 4.6's SqliteWriter drops the frames still queued when it is stopped: 501 of 2000)."""


NOT_GZIPPED = (".blf", ".db")
"""python-can reads and writes neither of these under gzip."""


class DamagedLog(DataError):
    """A log that broke after ``frames`` frames; the message says where and why."""

    def __init__(self, message: str, frames: int):
        self.frames = frames
        super().__init__(message)


def log_format(path: str) -> str:
    """The format suffix of ``path``, under a ``.gz``: ``.log`` for run.log.gz."""
    stem = path[:-3] if path.endswith(".gz") else path
    return os.path.splitext(stem)[1]


def check_log_path(path: str, what: str, suffixes: tuple[str, ...]) -> None:
    """A UsageError naming ``what`` unless ``path`` ends in one of ``suffixes`` (or that and .gz)."""
    if log_format(path) not in suffixes:
        raise UsageError(f"{what} {path}: expected a file ending in {', '.join(suffixes)} (or that and .gz)")
    if path.endswith(".gz") and log_format(path) in NOT_GZIPPED:
        raise UsageError(f"{what} {path}: python-can reads and writes {log_format(path)} only uncompressed")
    if log_format(path) == ".mf4" and getattr(can.io.mf4, "asammdf", None) is None:
        raise UsageError(f"{what} {path}: .mf4 needs asammdf (pip install 'python-can[mf4]')")


def read_frames(path: str) -> Iterator[Frame]:
    """Every frame of the log ``path``; DataError when it holds none, DamagedLog where it breaks."""
    if os.path.getsize(path) == 0:
        raise DataError(f"{path}: the log is empty (0 bytes): no frame to judge")
    count = 0
    if log_format(path) == ".log" and not path.endswith(".gz"):
        try:
            for count, frame in enumerate(read_candump(path), 1):
                yield frame
        except CandumpError as err:
            raise DamagedLog(f"{err} (after {count} frames)", count) from None
    else:
        reader: Any = None
        last = None
        try:
            reader = can.LogReader(path)
            for count, msg in enumerate(reader, 1):
                last = msg.timestamp
                yield (msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                       msg.is_remote_frame, msg.is_error_frame)
        except Exception as err:  # noqa: BLE001 - python-can's readers raise any kind on a damaged file
            where = _where(path, reader, err)
            after = f"after {count} frames" + (f", the last at {last:.6f} s" if last is not None else "")
            raise DamagedLog(f"{path}: damaged{where} ({after}): {type(err).__name__}: {err}", count) from None
        finally:
            if reader is not None:
                reader.stop()
    if count == 0:
        raise DataError(f"{path}: the log holds no frame: nothing to judge")


def _where(path: str, reader: Any, err: Exception) -> str:
    """" at byte offset N" where it can be told: the first byte that is not UTF-8, or the reader's position."""
    if isinstance(err, UnicodeDecodeError) and not path.endswith(".gz"):
        return f" at byte offset {_first_bad_utf8(path)}"
    try:
        offset = reader.file.tell()  # a binary reader's (BLF); a text one cannot tell in iteration
    except Exception:  # noqa: BLE001 - no file, a text file, a closed one
        return ""
    return f" near byte offset {offset}" if isinstance(offset, int) else ""


def _first_bad_utf8(path: str, chunk: int = 1 << 16) -> int:
    """The offset of the first byte of ``path`` that does not decode as UTF-8."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    done = 0
    with open(path, "rb") as f:
        while data := f.read(chunk):
            pending = len(decoder.getstate()[0])  # the bytes of a character the last chunk began
            try:
                decoder.decode(data)
            except UnicodeDecodeError as err:  # err.start counts from the pending bytes
                return done - pending + err.start
            done += len(data)
    return done
