"""The sd_notify protocol and the service watchdog, standard library only.

A service started with ``Type=notify`` tells systemd about itself by sending
newline-separated ``KEY=VALUE`` assignments, in one AF_UNIX datagram, to the
socket named by ``$NOTIFY_SOCKET`` (sd_notify(3); a leading ``@`` names a
socket in the abstract namespace). Outside systemd the variable is unset and
every method here does nothing, so the daemon needs no special case for a
terminal run.

Typical use by the daemon loop::

    notifier = Notifier.from_environment()
    pacer = WatchdogPacer.from_environment(notifier)
    ...                                   # open bus, load profiles
    notifier.ready("watching 4 drives")
    while running:
        now = time.monotonic()
        ...                               # one iteration
        pacer.maybe_ping(now, healthy=loop_is_healthy)
    notifier.stopping()

A failed send (systemd gone, socket removed) never raises: it is counted in
``Notifier.send_errors`` and logged once.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping, MutableMapping

log = logging.getLogger(__name__)

_ENV_SOCKET = "NOTIFY_SOCKET"
_ENV_WATCHDOG_USEC = "WATCHDOG_USEC"
_ENV_WATCHDOG_PID = "WATCHDOG_PID"


def _socket_address(value: str) -> str | None:
    """Map a ``$NOTIFY_SOCKET`` value to an AF_UNIX address, or None if unusable.

    ``@name`` is the abstract socket ``\\0name``; otherwise an absolute path.
    (systemd >= 254 also knows ``vsock:``, which a gateway PC never gets.)
    """
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None


def _monotonic_usec() -> int:
    # CLOCK_MONOTONIC, the clock systemd means by MONOTONIC_USEC=.
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000


class Notifier:
    """Sends sd_notify messages to one socket; a no-op without one.

    ``address`` is the AF_UNIX address (a path, or ``"\\0name"`` for the
    abstract namespace), or None to do nothing.
    """

    def __init__(self, address: str | None) -> None:
        self._address = address
        self.send_errors = 0  # datagrams that could not be sent

    @classmethod
    def from_environment(
        cls,
        environ: Mapping[str, str] = os.environ,
        *,
        unset_environment: bool = False,
    ) -> "Notifier":
        """Build from ``$NOTIFY_SOCKET``; disabled when it is unset or empty.

        ``unset_environment=True`` removes ``NOTIFY_SOCKET`` from ``environ``
        (which must then be mutable) so that child processes do not inherit
        it, like sd_notify(3)'s ``unset_environment``. (Under
        ``NotifyAccess=main`` systemd ignores children's messages anyway.)
        """
        value = environ.get(_ENV_SOCKET, "")
        if unset_environment and _ENV_SOCKET in environ:
            if not isinstance(environ, MutableMapping):
                raise TypeError("unset_environment=True needs a mutable environ")
            del environ[_ENV_SOCKET]
        if not value:
            return cls(None)
        address = _socket_address(value)
        if address is None:
            log.warning("NOTIFY_SOCKET=%r is not an absolute path or @name: "
                        "systemd notifications disabled", value)
        return cls(address)

    @property
    def enabled(self) -> bool:
        """True when there is a socket to send to."""
        return self._address is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` assignments in one datagram.

        Returns True if the datagram was sent, False when disabled or when the
        send failed (counted in ``send_errors``, logged the first time).
        """
        if self._address is None or not assignments:
            return False
        payload = "\n".join(assignments).encode("utf-8")
        try:
            with socket.socket(
                socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC
            ) as sock:
                sock.sendto(payload, self._address)
        except OSError as err:
            self.send_errors += 1
            if self.send_errors == 1:
                log.warning("cannot notify systemd at %r: %s (further failures "
                            "are counted, not logged)",
                            self._address.replace("\0", "@"), err)
            else:
                log.debug("sd_notify failed again (%d): %s", self.send_errors, err)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up (or a reload) is complete. Optional STATUS=."""
        if status is None:
            return self.notify("READY=1")
        return self.notify("READY=1", _status_assignment(status))

    def status(self, text: str) -> bool:
        """``STATUS=text``: one line shown by ``systemctl status``.

        CR and LF (which would end the assignment) become single spaces.
        """
        return self.notify(_status_assignment(text))

    def reloading(self, monotonic_usec: int | None = None) -> bool:
        """``RELOADING=1`` with ``MONOTONIC_USEC=`` (CLOCK_MONOTONIC, in µs).

        systemd >= 253 requires MONOTONIC_USEC= beside RELOADING=1 for
        ``Type=notify-reload``; 252 ignores it. Send ``ready`` when the
        reload is done. ``monotonic_usec`` defaults to the clock now.
        """
        if monotonic_usec is None:
            monotonic_usec = _monotonic_usec()
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={int(monotonic_usec)}")

    def stopping(self) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        return self.notify("STOPPING=1")

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: one unconditional keep-alive ping."""
        return self.notify("WATCHDOG=1")


def _status_assignment(text: str) -> str:
    one_line = " ".join(part for part in text.splitlines() if part)
    return "STATUS=" + one_line.strip()


class WatchdogPacer:
    """Decides when the main loop pings ``WATCHDOG=1``.

    systemd kills the service (SIGABRT) when no ping arrives for
    ``WATCHDOG_USEC`` µs. The loop pings at half that, and only while it is
    healthy, so a hung or sick loop is restarted. The pacer never reads a
    clock: the loop passes its own monotonic time (seconds) to
    ``maybe_ping``.

    Pings go to ``notifier``; ``watchdog_usec`` is the watchdog timeout in
    µs, or None (disabled).
    """

    def __init__(self, notifier: Notifier, watchdog_usec: int | None) -> None:
        if watchdog_usec is not None and watchdog_usec <= 0:
            raise ValueError(f"watchdog_usec must be positive, got {watchdog_usec}")
        self._notifier = notifier
        self._timeout_usec = watchdog_usec if notifier.enabled else None
        self._last_ping: float | None = None
        self.pings = 0  # sent (or attempted) so far

    @classmethod
    def from_environment(
        cls,
        notifier: Notifier,
        environ: Mapping[str, str] = os.environ,
        *,
        pid: int | None = None,
    ) -> "WatchdogPacer":
        """Read ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID`` (sd_watchdog_enabled(3)).

        Disabled when WATCHDOG_USEC is unset, not a positive integer, or when
        WATCHDOG_PID is set to a process other than ``pid`` (default: ours),
        i.e. the variables were inherited from a parent that is the real
        service.
        """
        raw = environ.get(_ENV_WATCHDOG_USEC, "")
        if not raw:
            return cls(notifier, None)
        try:
            usec = int(raw)
        except ValueError:
            usec = 0
        if usec <= 0:
            log.warning("WATCHDOG_USEC=%r is not a positive integer: watchdog "
                        "pings disabled", raw)
            return cls(notifier, None)
        raw_pid = environ.get(_ENV_WATCHDOG_PID, "")
        if raw_pid:
            own = os.getpid() if pid is None else pid
            try:
                target = int(raw_pid)
            except ValueError:
                target = -1
            if target != own:
                log.debug("WATCHDOG_PID=%s is not us (%d): watchdog not ours",
                          raw_pid, own)
                return cls(notifier, None)
        return cls(notifier, usec)

    @property
    def enabled(self) -> bool:
        """True when the service manager expects pings from us."""
        return self._timeout_usec is not None

    @property
    def timeout(self) -> float | None:
        """The watchdog timeout in seconds (WATCHDOG_USEC), or None."""
        return None if self._timeout_usec is None else self._timeout_usec / 1e6

    @property
    def interval(self) -> float | None:
        """Seconds between pings: half the timeout, or None when disabled."""
        return None if self._timeout_usec is None else self._timeout_usec / 2e6

    def maybe_ping(self, now: float, healthy: bool) -> bool:
        """Ping if enabled, ``healthy``, and half the timeout has passed.

        The first healthy call pings at once. ``now`` is a monotonic time in
        seconds. Returns True when a ping was sent. A failed send still
        counts as the ping of this interval (the notifier logs it); the
        next one is tried an interval later.
        """
        interval = self.interval
        if interval is None or not healthy:
            return False
        if self._last_ping is not None and now - self._last_ping < interval:
            return False
        self._last_ping = now
        self.pings += 1
        return self._notifier.watchdog()
