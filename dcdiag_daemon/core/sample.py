"""One step of one drive as the core judges it."""

from __future__ import annotations

import math

ROLES = ("current", "speed", "position", "planned_speed", "voltage")
"""The measurements of a step; ``voltage`` is optional in a layout."""


def finite(x: float) -> bool:
    """``math.isfinite(x)`` for the per-step path: compiled, ``math.isfinite`` is called through the
    interpreter (its name looked up in a dict, the float boxed), this is two comparisons of doubles.
    nan compares False with anything."""
    return -math.inf < x < math.inf


class Sample:
    """I, omega^(k), phi, omega*(k+1), U of step k, measured at ``time`` (s).

    A plain class with its own ``__init__``, not a dataclass or a named
    tuple: one is made per step of every drive, and compiled (setup.py) such a
    class is a C struct built by a C call, where a dataclass's generated
    ``__init__`` or a named tuple's ``__new__`` stays interpreted.

    ``voltage`` is nan where the layout carries none.  ``continuous`` is False
    when the step is not the one after the previous (steps were lost between,
    core/assembly.py): whatever looks across steps must start afresh.
    """

    def __init__(self, time: float, current: float, speed: float, position: float, planned_speed: float,
                 voltage: float, continuous: bool = True):
        self.time = time
        self.current = current
        self.speed = speed
        self.position = position
        self.planned_speed = planned_speed
        self.voltage = voltage
        self.continuous = continuous

    def __repr__(self) -> str:
        return (f"Sample(time={self.time!r}, current={self.current!r}, speed={self.speed!r}, "
                f"position={self.position!r}, planned_speed={self.planned_speed!r}, voltage={self.voltage!r}, "
                f"continuous={self.continuous!r})")
