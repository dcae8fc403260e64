"""The one exception tree of dcdiag: a root and the few branches a caller catches.

As python-can's ``CanError`` tree, a caller catches a branch, not a module's
class: everything dcdiag raises on purpose is a ``DcdiagError``, and which
branch it is on says whose fault it is and so how the process ends
(``exitcodes.exit_status`` maps branch to exit status, in one place)::

    DcdiagError                  anything else dcdiag raises: a runtime failure (exit 1)
    ├── UsageError               the command line asks for something impossible (64, EX_USAGE)
    │   └── FaultSpecError       (core/faults.py) a --fault spec
    ├── ConfigurationError       a profile, DBC or bus setting that cannot work (78, EX_CONFIG)
    │   ├── ProfileError         file, key and what was expected
    │   ├── UnitError            (units.py) a quantity not in a unit of its kind
    │   └── BusConfigError       (bus.py) no channel, unknown interface
    ├── DataError                recorded or received data that cannot be read (65, EX_DATAERR)
    │   ├── CandumpError         (candump.py) a line of a candump log
    │   └── MalformedFrame       (codec.py) a frame whose content is no measurement
    ├── BusError                 the bus failed while running (1: systemd restarts the daemon)
    │   ├── TransmitQueueFull    ENOBUFS: the frame was not sent
    │   ├── BusUnavailable       ENETDOWN, ENXIO: the frame was not sent
    │   └── NoSocketCan          (bus.py) EAFNOSUPPORT: the kernel has no CAN; the daemon exits
    ├── StatusSocketError        (status_socket.py) the status socket cannot be served or followed
    └── CalibrationError         (core/gamma_placement.py) the spaces cannot be separated as asked

Classes that were ``ValueError`` or ``OSError`` before the tree keep that
base too, so an ``except ValueError`` written against them still holds.
This module imports nothing: the core may raise its errors, and the
compiled modules import no shell module to get theirs.
"""

from __future__ import annotations


class DcdiagError(Exception):
    """The root: every error dcdiag raises on purpose; its message is one line for the user."""


class UsageError(DcdiagError):
    """The command line cannot mean anything: an unknown flag, a missing argument, a bad value."""


class ConfigurationError(DcdiagError):
    """A setting that cannot work: restarting with the same configuration cannot help."""


class DataError(DcdiagError):
    """Data (a recorded log, a received frame) that cannot be read as what it should be."""


class BusError(DcdiagError):
    """The CAN bus failed at run time: a restart, or waiting, may help."""


class ProfileError(ConfigurationError, ValueError):
    """A profile that cannot be used: file, key and what was expected."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key = source, key
        super().__init__(f"{source}: {key}: {message}" if key else f"{source}: {message}")


class TransmitQueueFull(BusError):
    """The interface's transmit queue is full (ENOBUFS): the frame was not sent."""


class BusUnavailable(BusError):
    """The interface is down or gone (ENETDOWN, ENXIO): the frame was not sent."""
