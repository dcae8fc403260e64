"""One step of one drive as the core judges it."""

from __future__ import annotations

from typing import NamedTuple

ROLES = ("current", "speed", "position", "planned_speed", "voltage")
"""The measurements of a step; ``voltage`` is optional in a layout."""


class Sample(NamedTuple):
    """I, omega^(k), phi, omega*(k+1), U of step k, measured at ``time`` (s).

    A named tuple, not a dataclass: one is made per step of every drive, and a
    tuple is the cheapest immutable record Python makes.

    ``voltage`` is nan where the layout carries none.  ``continuous`` is False
    when the step does not follow the previous one within 1.5 steps: whatever
    looks across steps must start afresh.
    """

    time: float
    current: float
    speed: float
    position: float
    planned_speed: float
    voltage: float
    continuous: bool = True
