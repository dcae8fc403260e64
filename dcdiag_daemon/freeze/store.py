"""Freeze-frame files: one candump ``.log`` per raise under ``<state dir>/freeze/``, bounded.

A file is written under a temporary name (``….log.part``) from the raise
on, completed, flushed and fsynced, then renamed to its own name and the
directory fsynced: a file with its own name is complete, whatever happened
after.  A ``.part`` file is what a crash (``kill -9``, power loss) left
mid-write; :meth:`FreezeStore.start` removes them.

Beside a file may stand its state header, ``….state.json`` (freeze/state.py:
the drive's judging state where the file's frames begin, which ``replay``
loads), written the same way just before the file gets its name; a header
without its file (a crash between the two renames) is removed at start too.
The ``.log`` itself stays a plain candump log.

Names sort by time: ``20261215T031200.123Z_x-axis_unidentifiable.log``
(the raise's time in UTC, the drive, the fault).  The store keeps at most
``max_files`` files and ``max_bytes`` bytes of them; the oldest go first.

The disk may refuse (full, read-only, gone): the store says so once per
kind of refusal through ``warn`` and drops that capture; it never raises,
so judging never stops for a freeze frame.
"""

from __future__ import annotations

import errno
import os
import re
from collections import deque
from collections.abc import Callable, Iterable
from datetime import datetime, timezone
from pathlib import Path

from ..candump import candump_line
from ..history import fsync_directory, write_all
from .capture import Frame

FREEZE_DIRECTORY = "freeze"  # under the state directory
SUFFIX = ".log"
PART_SUFFIX = ".part"  # appended to the name while it is written
STATE_SUFFIX = ".state.json"  # a file's state header: its name with this in place of SUFFIX
DEFAULT_MAX_FILES = 200
DEFAULT_MAX_MB = 100.0
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def freeze_name(raise_time: float, drive: str, fault: str) -> str:
    """``<UTC time with ms>_<drive>_<fault>.log``, safe as a file name whatever the drive is called."""
    when = datetime.fromtimestamp(raise_time, timezone.utc)
    stamp = when.strftime("%Y%m%dT%H%M%S.") + f"{when.microsecond // 1000:03d}Z"
    return f"{stamp}_{_UNSAFE.sub('-', drive)}_{_UNSAFE.sub('-', fault)}{SUFFIX}"


def state_header_name(name: str) -> str:
    """The state header's name of the freeze file ``name`` (``….log`` -> ``….state.json``)."""
    return (name[:-len(SUFFIX)] if name.endswith(SUFFIX) else name) + STATE_SUFFIX


class FreezeStore:
    """The freeze-frame files in ``directory``; one writer (freeze/writer.py's thread) per directory."""

    def __init__(self, directory: str | os.PathLike, *, max_files: int = DEFAULT_MAX_FILES,
                 max_bytes: int = int(DEFAULT_MAX_MB * 1e6), channel: str = "can0",
                 warn: Callable[[str], None] = lambda text: None):
        if max_files < 1:
            raise ValueError(f"--freeze-max-files must be at least 1, got {max_files}")
        if max_bytes < 1:
            raise ValueError(f"--freeze-max-mb must be positive, got {max_bytes / 1e6:g}")
        self.directory = Path(directory)
        self.max_files = max_files
        self.max_bytes = max_bytes
        self.channel = channel
        self.warn = warn
        self.written = 0  # files completed
        self.dropped = 0  # captures the disk refused
        self.removed = 0  # files removed to stay within the bounds
        self.removed_parts = 0  # .part files a crash left, removed by start()
        self._kept: deque[tuple[str, int]] = deque()  # (name, size) of the complete files, oldest first
        self._bytes = 0
        self._writing: dict[str, tuple[int, int]] = {}  # name -> (fd of its .part file, bytes written)
        self._said: set[int] = set()

    def start(self) -> int:
        """Create the directory, remove the ``.part`` files a crash left, and list the complete ones.

        Returns how many ``.part`` files were removed.
        """
        removed = 0
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            complete, headers = [], {}
            with os.scandir(self.directory) as entries:
                for entry in entries:
                    if entry.name.endswith((SUFFIX + PART_SUFFIX, STATE_SUFFIX + PART_SUFFIX)):
                        os.unlink(entry.path)
                        removed += 1
                    elif entry.name.endswith(SUFFIX) and entry.is_file():
                        complete.append((entry.name, entry.stat().st_size))
                    elif entry.name.endswith(STATE_SUFFIX) and entry.is_file():
                        headers[entry.name] = entry.stat().st_size
            for name, size in list(complete):
                header = headers.pop(state_header_name(name), None)
                if header is not None:
                    complete[complete.index((name, size))] = (name, size + header)
            for orphan in headers:  # its file never got its name
                os.unlink(self.directory / orphan)
                removed += 1
        except OSError as err:
            self._refused(err)
            self.removed_parts = removed
            return removed
        self.removed_parts = removed
        complete.sort()
        self._kept = deque(complete)
        self._bytes = sum(size for _, size in complete)
        return removed

    @property
    def files(self) -> list[str]:
        """The complete files' names, oldest first."""
        return [name for name, _ in self._kept]

    def begin(self, name: str, frames: Iterable[Frame]) -> bool:
        """Open ``name`` under its temporary name and write the frames so far; False if the disk refused."""
        part = self.directory / (name + PART_SUFFIX)
        try:
            fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o640)
        except OSError as err:
            self.dropped += 1
            self._refused(err)
            return False
        self._writing[name] = (fd, 0)
        return self._write(name, frames)

    def finish(self, name: str, frames: Iterable[Frame], header: bytes | None = None) -> bool:
        """Write the last frames, fsync, write ``header`` (its state header) beside it, give both their own
        names; then keep to the bounds."""
        if name not in self._writing or not self._write(name, frames):
            return False
        fd, size = self._writing.pop(name)
        part = self.directory / (name + PART_SUFFIX)
        try:
            os.fsync(fd)
        except OSError as err:
            self._abandon(name, fd, err)
            return False
        _close_quietly(fd)
        header_path = self.directory / state_header_name(name)
        header_part = header_path.with_name(header_path.name + PART_SUFFIX)
        try:
            if header is not None:
                _write_file(header_part, header)
                os.rename(header_part, header_path)
                size += len(header)
            os.rename(part, self.directory / name)
            fsync_directory(self.directory)
        except OSError as err:
            for path in (part, header_part, header_path):
                _unlink_quietly(path)
            self.dropped += 1
            self._refused(err)
            return False
        self.written += 1
        self._kept.append((name, size))
        self._bytes += size
        self._keep_bounds()
        return True

    def close(self) -> None:
        """Remove what is still being written (a stop before its window ended is handled by the caller)."""
        for name in list(self._writing):
            fd, _ = self._writing.pop(name)
            _close_quietly(fd)
            _unlink_quietly(self.directory / (name + PART_SUFFIX))

    def _write(self, name: str, frames: Iterable[Frame]) -> bool:
        fd, size = self._writing[name]
        channel = self.channel
        data = "".join(candump_line(t, i, d, x, r, channel) for t, i, d, x, r in frames).encode("ascii")
        try:
            write_all(fd, data)
        except OSError as err:
            self._writing.pop(name)
            self._abandon(name, fd, err)
            return False
        self._writing[name] = (fd, size + len(data))
        return True

    def _abandon(self, name: str, fd: int, err: OSError) -> None:
        _close_quietly(fd)
        _unlink_quietly(self.directory / (name + PART_SUFFIX))
        self.dropped += 1
        self._refused(err)

    def _keep_bounds(self) -> None:
        while len(self._kept) > 1 and (len(self._kept) > self.max_files or self._bytes > self.max_bytes):
            name, size = self._kept.popleft()
            self._bytes -= size
            _unlink_quietly(self.directory / state_header_name(name))
            try:
                os.unlink(self.directory / name)
            except FileNotFoundError:
                pass
            except OSError as err:
                self._refused(err)
                continue
            self.removed += 1

    def _refused(self, err: OSError) -> None:
        code = err.errno or 0
        if code in self._said:
            return
        self._said.add(code)
        kind = errno.errorcode.get(code, "error")
        self.warn(f"freeze frames not kept in {self.directory}: {err.strerror or err} ({kind}); "
                  f"judging goes on; said once")


def _write_file(path: Path, data: bytes) -> None:
    """``data`` into a new file ``path``, fsynced."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o640)
    try:
        write_all(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def _close_quietly(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass


def _unlink_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass
