"""Placing gamma between the serviceable runs' c_run and the faults, and reading it back as a ratio."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import DcdiagError
from .criterion import Criterion

DEFAULT_MARGIN = 0.1
"""The default gamma lies below the least serviceable c_run by this share of it (see ``choose_gamma``)."""
GAMMA_DIGITS = 3
"""gamma is rounded down to this many significant digits, the value written into a profile."""


class CalibrationError(DcdiagError, ValueError):
    """The serviceable and faulty spaces cannot be separated as asked."""


def round_down(value: float, digits: int = GAMMA_DIGITS) -> float:
    """``value`` rounded towards -inf to ``digits`` significant digits (a lower gamma alarms less).

    The caller checks that the result stays below the bound it must respect.
    """
    if value == 0.0 or not math.isfinite(value):
        return value
    value = float(f"{value:.12g}")  # drop the noise of the arithmetic before: 0.2 - 0.5 * 0.2 is 0.3
    exponent = math.floor(math.log10(abs(value))) - digits + 1
    scale = 10.0**exponent
    rounded = math.floor(value / scale) * scale
    rounded = float(f"{rounded:.{digits}g}")
    return rounded if rounded <= value else float(f"{rounded - scale:.{digits}g}")


def choose_gamma(healthy_c: Sequence[float], margin: float = DEFAULT_MARGIN,
                 false_alarm_rate: float | None = None) -> tuple[float, float]:
    """(gamma, bound): gamma between the serviceable c_run and the faults, and the bound it respects.

    Without a rate: bound = the least serviceable c_run (every gamma below it
    raises no alarm on these runs) and gamma = bound - margin * |bound|.
    With ``false_alarm_rate`` R: k = floor(R * runs) runs may raise; bound =
    the (k+1)-th smallest c_run and gamma the midpoint between it and the
    k-th smallest (the default placement when k = 0).  A run raises at gamma
    iff gamma >= its c_run.  gamma is then rounded down (``round_down``).
    """
    c = np.sort(np.asarray(healthy_c, dtype=float))
    if c.size == 0:
        raise CalibrationError("no serviceable run to place gamma against")
    if not margin >= 0.0:
        raise ValueError(f"margin must be >= 0; got {margin}")
    k = 0
    if false_alarm_rate is not None:
        if not 0.0 <= false_alarm_rate < 1.0:
            raise ValueError(f"false-alarm rate must be in [0, 1); got {false_alarm_rate}")
        k = min(int(math.floor(false_alarm_rate * c.size + 1e-9)), c.size - 1)
    bound = float(c[k])
    if bound == -math.inf:
        raise CalibrationError(
            f"{int(np.isneginf(c).sum())} of {c.size} serviceable runs raise at any gamma "
            "(at least raise_count stalled steps in a window): no gamma keeps them quiet")
    if bound == math.inf:
        raise CalibrationError("no serviceable run has raise_count judged steps in a window: nothing to bound gamma")
    if k == 0:
        gamma = bound - margin * abs(bound)
    else:
        below = float(c[k - 1])
        gamma = 0.5 * (below + bound) if math.isfinite(below) else bound - margin * abs(bound)
    gamma = round_down(gamma)
    if gamma >= bound:  # a rounding that reached the bound: one step further down
        gamma = round_down(math.nextafter(bound, -math.inf))
    return gamma, bound



def effective_ratio(criterion: Criterion, value):
    """The ratio omega*(k+1)/omega^(k) at which the nominal model gives this eq. 19 value.

    det A~ = (1 - T R/L)(2 - T kfr/J - r) + T^2 kE kM/(L J) solved for r; -inf gives +inf.
    """
    m, t = criterion.motor, criterion.step
    det = np.cbrt(np.asarray(value, dtype=float) / criterion.det_c)
    coupling = t * t * m.kE * m.kM / (m.L * m.J)
    return 2.0 - t * m.kfr / m.J - (det - coupling) / (1.0 - t * m.R / m.L)
