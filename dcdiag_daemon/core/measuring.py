"""The measuring system: eq. 6 and 8-17.

y = C x with C = diag(1 + e_i); e_i is the relative error of channel i,
normally distributed with sigma_i = h_i / 3, where h_i is the channel's
relative accuracy (its accuracy class).  The worst cases take every e_i at
-h_i or at +h_i.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def measurement_matrix(relative_errors: Sequence[float]) -> np.ndarray:
    """C = diag(1 + e_i) of eq. 8 for the relative errors e_i of one step."""
    return np.diag(1.0 + np.asarray(relative_errors, dtype=float))


def det_c_lower(h: Sequence[float]) -> float:
    """det C_n = prod(1 - h_i), every channel at its low worst case (eq. 9-10)."""
    return math.prod(1.0 - hi for hi in h)


def det_c_upper(h: Sequence[float]) -> float:
    """det C_n = prod(1 + h_i), every channel at its high worst case (eq. 13)."""
    return math.prod(1.0 + hi for hi in h)


def det_c_lower_first_order(h: Sequence[float]) -> float:
    """1 - sum(h_i): eq. 10 without second and higher order terms (eq. 11-12)."""
    return 1.0 - math.fsum(h)


def det_c_upper_first_order(h: Sequence[float]) -> float:
    """1 + sum(h_i) (eq. 13-14)."""
    return 1.0 + math.fsum(h)


def measuring_system_identifiable(h: Sequence[float]) -> bool:
    """The condition of eq. 16-17: sum(h_i) < 1."""
    return math.fsum(h) < 1.0
