"""Process exit statuses, as systemd's Restart=/RestartPreventExitStatus= read them.

The status of a failure follows from the branch of its error (errors.py),
here and nowhere else.
"""

from __future__ import annotations

from .errors import ConfigurationError, DataError, UsageError

#: Clean exit: systemd does not restart (Restart=on-failure).
EXIT_OK = 0
#: Runtime failure (bus lost, internal error): restarted by Restart=on-failure.
EXIT_FAILURE = 1
#: EX_USAGE from sysexits.h: the command line is wrong (argparse's own 2 is not used).
#: The unit's RestartPreventExitStatus= holds it: a restart runs the same command line.
EXIT_USAGE = 64
#: EX_DATAERR: a recorded log that cannot be read, or holds no frame.
EXIT_DATAERR = 65
#: EX_CONFIG: bad configuration (a profile, its DBC, the bus settings). The unit's
#: RestartPreventExitStatus= stops a restart loop that cannot help.
EXIT_CONFIG = 78

_BY_BRANCH = ((UsageError, EXIT_USAGE), (DataError, EXIT_DATAERR), (ConfigurationError, EXIT_CONFIG))


def exit_status(error: BaseException) -> int:
    """The exit status of a command that ``error`` ended: by its branch, else a runtime failure."""
    for branch, status in _BY_BRANCH:
        if isinstance(error, branch):
            return status
    return EXIT_FAILURE
