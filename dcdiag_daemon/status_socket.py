"""The status socket: the daemon publishes its snapshots, ``monitor`` follows them.

A local, read-only AF_UNIX stream socket, ``status.sock`` in the daemon's
runtime directory (``$RUNTIME_DIRECTORY``, which the unit's
``RuntimeDirectory=dcdiag-daemon`` sets, else ``/run/dcdiag-daemon``).  Each
connected client gets one JSON line per snapshot, about four a second; the
daemon never reads what a client sends (it is discarded), so the socket
cannot change anything.  Following it needs no rights on the bus, only the
right to connect to the socket.

The socket is mode 0660, owned by the daemon's user and group: a user in
group ``dcdiag`` (the maintenance staff who may read the fault history, see
``StateDirectoryMode=0750`` in the unit) may follow it, nobody else.  0666
would buy nothing: ``RuntimeDirectoryMode=0750`` already keeps others out of
the directory, and the machine's state is not everybody's business.  The
mode is set with chmod after bind, because the unit's ``UMask=0027`` would
otherwise leave it 0750, and connecting to a socket needs write permission.

The daemon's side, :class:`StatusServer`, never blocks its main loop:
:meth:`StatusServer.publish` accepts waiting clients, queues one line to each
and sends what the kernel takes at once.  A client that falls behind by more
than ``max_buffer`` bytes (a suspended or stuck ``monitor``; with the
kernel's own buffer that is some ten seconds of snapshots of 8 drives) is
dropped, as is one that has gone.

The lines are strict JSON (RFC 8259), which any reader takes: a snapshot's
nan (a value not evaluated) is ``null``, its infinities (a stalled drive's
-inf) the strings ``"-inf"`` and ``"inf"``; every line carries
``"schema": SCHEMA_VERSION``, and a follower refuses a line of another
version instead of misreading it.  README: The status socket's schema.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import logging
import os
import socket
import stat
from collections.abc import Mapping
from typing import Any
from pathlib import Path

from .errors import DcdiagError
from .status import DriveStatus, Snapshot

log = logging.getLogger(__name__)

DEFAULT_RUNTIME_DIRECTORY = "/run/dcdiag-daemon"
SOCKET_NAME = "status.sock"
DEFAULT_SOCKET_TEXT = f"$RUNTIME_DIRECTORY/{SOCKET_NAME}, else {DEFAULT_RUNTIME_DIRECTORY}/{SOCKET_NAME}"
"""Where the socket is by default, as the daemon's and the monitor's --help say it."""
SOCKET_MODE = 0o660
MAX_CLIENTS = 256  # followers served at once (a campaign ran 200); each may queue up to MAX_BUFFER
MAX_BUFFER = 256 * 1024  # bytes queued for one client before it counts as stuck (~ 25 snapshots of 8 drives)
MAX_LINE = 16 * 1024 * 1024  # a client refuses a longer line: that is no snapshot
FOLLOW_TIMEOUT = 10.0  # s without a line: the daemon is hung (its watchdog will say so)
ACCEPTS_PER_PUBLISH = 8  # beyond max_clients: the rest wait in the backlog for the next publish
DISCARD_PER_PUBLISH = 16  # reads of 4 KiB of what a client wrote, per publish
_NOSIGNAL = getattr(socket, "MSG_NOSIGNAL", 0)  # EPIPE, never SIGPIPE, whatever the process's handler


class StatusSocketError(DcdiagError, OSError):
    """The status socket cannot be served or followed; the message says why and where.

    The OS error behind it, if any, is its ``__cause__``.
    """


class NoDaemon(StatusSocketError):
    """Nobody listens at the socket's path."""


def default_socket_path(environ: Mapping[str, str] = os.environ) -> Path:
    """``$RUNTIME_DIRECTORY/status.sock`` (its first entry), else ``/run/dcdiag-daemon/status.sock``."""
    first = environ.get("RUNTIME_DIRECTORY", "").split(":", 1)[0]
    return Path(first or DEFAULT_RUNTIME_DIRECTORY) / SOCKET_NAME


SCHEMA_VERSION = 1
"""Of the snapshot lines: raised when a field changes meaning or goes, not when one is added."""


def encode(snapshot: Snapshot) -> bytes:
    """One snapshot as one line of strict JSON."""
    data = {"schema": SCHEMA_VERSION, **_strict(snapshot.to_dict())}
    return (json.dumps(data, separators=(",", ":"), ensure_ascii=False, allow_nan=False) + "\n").encode()


def decode(line: bytes) -> Snapshot:
    """The snapshot of one line; ValueError for a line of another schema version."""
    data = json.loads(line)
    if not isinstance(data, dict) or data.pop("schema", None) != SCHEMA_VERSION:
        raise ValueError(f"not a snapshot of schema version {SCHEMA_VERSION}")
    return Snapshot.from_dict(_numbers(data, Snapshot))


def _strict(value: Any) -> Any:
    """``value`` with nan as None and the infinities as "inf" and "-inf": no JSON reader refuses it."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


_NON_FINITE = {"-inf": -math.inf, "inf": math.inf, None: math.nan}


def _float(value: Any) -> float:
    """A float field's value from its strict JSON; KeyError for anything else."""
    return value if isinstance(value, (int, float)) else _NON_FINITE[value]


def _numbers(data: dict, cls: type) -> dict:
    """``_strict`` undone for the fields of ``cls`` (Snapshot, DriveStatus) that hold floats."""
    out = dict(data)
    for f in dataclasses.fields(cls):
        if f.name not in out:
            continue
        kind, value = str(f.type), out[f.name]  # postponed annotations: the type as written
        if kind == "float":
            out[f.name] = _float(value)
        elif kind == "tuple[float, ...]":
            out[f.name] = [_float(v) for v in value]
        elif kind == "dict[str, float]":
            out[f.name] = {k: _float(v) for k, v in value.items()}
        elif f.name == "drives":
            out[f.name] = [_numbers(d, DriveStatus) for d in value]
    return out


class _Client:
    __slots__ = ("sock", "pending")

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.pending = bytearray()


class StatusServer:
    """The daemon's end: bound and listening on construction, serviced by :meth:`publish`.

    :param path: the socket file; its directory must exist (under systemd,
        ``RuntimeDirectory=`` creates it).  A socket file left by a crashed
        daemon (nobody listening) is replaced; a live one, or any other kind
        of file, raises :class:`StatusSocketError`.
    :param max_clients: clients beyond this are accepted and closed at once.
    :param max_buffer: bytes queued for a client that has not taken them;
        a client over it is dropped.
    """

    def __init__(self, path: str | os.PathLike | None = None, *, max_clients: int = MAX_CLIENTS,
                 max_buffer: int = MAX_BUFFER, mode: int = SOCKET_MODE):
        self.path = Path(path) if path is not None else default_socket_path()
        self.max_clients = max_clients
        self.max_buffer = max_buffer
        self.clients: list[_Client] = []
        self.dropped = 0  # clients dropped for falling behind
        self.refused = 0  # clients closed for exceeding max_clients
        self._listener = self._bind(mode)
        st = os.stat(self.path)
        self._identity = (st.st_dev, st.st_ino)

    def _bind(self, mode: int) -> socket.socket:
        _remove_stale(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        bound = False
        try:
            sock.bind(os.fspath(self.path))
            bound = True
            os.chmod(self.path, mode)
            # the kernel's limit, not max_clients: clients wait in the queue between two publishes,
            # and a queue of 8 refused 191 of 200 clients connecting at once
            sock.listen(socket.SOMAXCONN)
            sock.setblocking(False)
        except OSError as err:
            sock.close()
            if bound:
                self.path.unlink(missing_ok=True)
            raise StatusSocketError(f"cannot serve the status socket {self.path}: {err.strerror or err}") from err
        return sock

    def publish(self, snapshot: Snapshot) -> None:
        """Accept waiting clients and send each one this snapshot; never blocks."""
        if self._listener is None:
            return
        self._accept()
        if not self.clients:
            return  # no one to encode for
        line = encode(snapshot)
        for client in list(self.clients):
            self._send(client, line)

    def _accept(self) -> None:
        for _ in range(self.max_clients + ACCEPTS_PER_PUBLISH):  # a flood of connects cannot hold the loop
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:  # EMFILE and the like: try again next time
                log.warning("status socket %s: cannot accept a client: %s", self.path, err)
                return
            if len(self.clients) >= self.max_clients:
                self._forget_departed()
            if len(self.clients) >= self.max_clients:
                self.refused += 1
                sock.close()
                continue
            sock.setblocking(False)
            self.clients.append(_Client(sock))

    def _forget_departed(self) -> None:
        """Drop the clients that have closed since the last publish: their places are free."""
        for client in list(self.clients):
            try:
                _discard_input(client.sock)
            except OSError:
                self._drop(client)

    def _send(self, client: _Client, line: bytes) -> None:
        if client.pending and len(client.pending) + len(line) > self.max_buffer:
            self.dropped += 1
            log.info("status socket %s: dropped a client %d bytes behind", self.path, len(client.pending))
            self._drop(client)
            return
        client.pending += line
        try:
            _discard_input(client.sock)
            sent = client.sock.send(client.pending, _NOSIGNAL)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EPIPE, ECONNRESET, or it said goodbye: gone
            self._drop(client)
            return
        del client.pending[:sent]

    def _drop(self, client: _Client) -> None:
        self.clients.remove(client)
        client.sock.close()

    def close(self) -> None:
        """Close every client and the socket, and remove the socket file if it is still ours."""
        for client in list(self.clients):
            self._drop(client)
        if self._listener is None:
            return
        self._listener.close()
        self._listener = None
        try:
            st = os.stat(self.path)
            if (st.st_dev, st.st_ino) == self._identity:
                os.unlink(self.path)
        except FileNotFoundError:
            pass

    def __enter__(self) -> "StatusServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _discard_input(sock: socket.socket) -> None:
    """Read and drop what a client sent (a bounded amount); an end of file means it has gone."""
    for _ in range(DISCARD_PER_PUBLISH):
        try:
            data = sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        if not data:
            raise ConnectionResetError(errno.ECONNRESET, "client closed")


def _remove_stale(path: Path) -> None:
    """Unlink a socket file nobody listens on; refuse a live socket or any other file."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise StatusSocketError(f"cannot serve the status socket {path}: a file that is not a socket is in the way")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(os.fspath(path))
    except ConnectionRefusedError:  # left by a daemon that died without closing it
        log.info("removing the stale status socket %s", path)
        os.unlink(path)
        return
    except OSError as err:
        raise StatusSocketError(f"cannot serve the status socket {path}: {err.strerror or err}") from err
    finally:
        probe.close()
    raise StatusSocketError(f"cannot serve the status socket {path}: another dcdiag-daemon is listening on it")


# -- the client -------------------------------------------------------------------

def connect(path: str | os.PathLike, timeout: float | None = FOLLOW_TIMEOUT) -> socket.socket:
    """A socket connected to the daemon at ``path``, or :class:`NoDaemon` saying why not."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(os.fspath(path))
    except (FileNotFoundError, ConnectionRefusedError) as err:
        sock.close()
        why = "socket not found" if isinstance(err, FileNotFoundError) else "connection refused"
        raise NoDaemon(f"no dcdiag-daemon at {path}: is it running? ({why})") from err
    except PermissionError as err:
        sock.close()
        raise StatusSocketError(f"may not follow the dcdiag-daemon at {path}: permission denied "
                                "(the socket is for the daemon's group, e.g. dcdiag)") from err
    except OSError as err:
        sock.close()
        raise StatusSocketError(f"cannot connect to {path}: {err.strerror or err}") from err
    sock.settimeout(timeout)
    return sock


def follow(path: str | os.PathLike | None = None, timeout: float | None = FOLLOW_TIMEOUT) -> "Follower":
    """The daemon's snapshots as they come (an iterator); it ends when the daemon closes the connection.

    Connects at once, so a missing daemon raises :class:`NoDaemon` here, not
    at the first ``next``.  No line for ``timeout`` seconds raises
    :class:`StatusSocketError`.
    """
    return Follower(Path(path) if path is not None else default_socket_path(), timeout)


class Follower:
    """An iterator of the snapshots from one connection; close it, or use it in ``with``."""

    def __init__(self, path: Path, timeout: float | None = FOLLOW_TIMEOUT):
        self.path = path
        self.timeout = timeout
        self._sock = connect(path, timeout)
        self._stream = self._sock.makefile("rb")

    def __iter__(self) -> "Follower":
        return self

    def __next__(self) -> Snapshot:
        try:
            line = self._stream.readline(MAX_LINE)
        except TimeoutError as err:
            raise StatusSocketError(f"no status from the dcdiag-daemon at {self.path} for {self.timeout:g} s") from err
        if len(line) >= MAX_LINE and not line.endswith(b"\n"):
            raise StatusSocketError(f"a line from {self.path} longer than {MAX_LINE} bytes")
        if not line.endswith(b"\n"):  # closed, perhaps cut short by a drop for falling behind
            raise StopIteration
        try:
            return decode(line)
        except (ValueError, KeyError, TypeError) as err:  # another version of the daemon, or not one at all
            raise StatusSocketError(f"cannot read the status from {self.path}: {type(err).__name__}: {err}") from err

    def close(self) -> None:
        self._stream.close()
        self._sock.close()

    def __enter__(self) -> "Follower":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
