"""Plain status lines: on a terminal with time and colour, under journald with priorities.

Under journald (``$JOURNAL_STREAM`` set) or ``--no-tui`` lines carry a
``<N>`` syslog priority prefix, which journald stores as the priority, and
neither colour nor timestamp (the journal has its own).
"""

from __future__ import annotations

import os
import sys
from typing import TextIO

from rich.console import Console
from rich.text import Text

from .status import EventLine, clock_text

_STYLES = {3: "bold red", 4: "yellow", 5: "green", 6: ""}


def under_journal(environ=os.environ) -> bool:
    return bool(environ.get("JOURNAL_STREAM"))


def one_line(text: str) -> str:
    """``text`` on one line: the journal's last line, the one an operator reads, says it all."""
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


class LineReporter:
    def __init__(self, stream: TextIO | None = None, *, plain: bool):
        self.stream = stream or sys.stderr
        self.plain = plain
        self._console = None if plain else Console(file=self.stream, highlight=False, soft_wrap=True)

    def line(self, event: EventLine) -> None:
        if self.plain:
            self.stream.write(f"<{event.priority}>{event.text}\n")
            self.stream.flush()
        else:
            self._console.print(Text(f"{clock_text(event.time)} {event.text}", style=_STYLES.get(event.priority, "")))
