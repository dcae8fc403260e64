"""One step of one drive as the core judges it."""

from __future__ import annotations

from dataclasses import dataclass

ROLES = ("current", "speed", "position", "planned_speed", "voltage")
"""The measurements of a step; ``voltage`` is optional in a layout."""


@dataclass(frozen=True, slots=True)
class Sample:
    """I, omega^(k), phi, omega*(k+1), U of step k, measured at ``time`` (s).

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
