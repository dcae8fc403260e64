"""The subcommands of ``dcdiag-daemon``: one module each, with ``add_subparser``."""

from ..errors import UsageError

LOG_SUFFIXES = (".log", ".asc", ".blf")
"""Log formats by suffix, as python-can's Logger and LogReader pick them."""
LOG_CHANNEL = "vcan0"
"""The channel named in a log the tools write, as candump names it."""


def check_log_suffix(path: str, what: str) -> None:
    """A UsageError naming ``what`` unless ``path`` is a log python-can reads and writes."""
    if not path.endswith(LOG_SUFFIXES):
        raise UsageError(f"{what} {path}: expected a file ending in {', '.join(LOG_SUFFIXES)}")
