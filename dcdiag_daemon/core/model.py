"""The DC drive's discrete state matrix per step, in closed form: the scalars of the per-step path.

Compiled (setup.py COMPILED): the daemon evaluates these once per step of
every drive, where numpy's call overhead would dominate.  The paper's
matrices themselves (eq. 20-22), and the same closed form over arrays of
steps for replay and calibration, are in ``core.model_arrays`` (plain
Python, numpy); tests check that the two agree.
"""

from __future__ import annotations

from typing import Final

from .profile import MotorParameters

N_STATES: Final = 3  # n of eq. 19: current, speed, angle


def load_torque_from_plan(p: MotorParameters, step: float, w_measured: float, w_planned: float) -> float:
    """M_H(k) = (omega*(k+1) - omega^(k)) * J / T (eq. 23)."""
    return (w_planned - w_measured) * p.J / step


def det_state_matrix(p: MotorParameters, step: float, w_measured: float, w_planned: float) -> float:
    """det A~_k in closed form, scalar (``StateMatrix``)."""
    return StateMatrix(p, step).det(w_measured, w_planned)


class StateMatrix:
    """det A~_k of one drive, per step: its terms that do not depend on the step's speeds, taken once.

    The third column of A~_k is [0, 0, 1], so det A~_k is the 2x2 minor of
    current and speed.  Substituting M_H(k) of eq. 23 into A~22:
        A~22 = 2 - T*kfr/J - omega*(k+1)/omega^(k)
        det A~_k = (1 - T*R/L) * A~22 + T^2*kE*kM/(L*J)
    Taken apart as the expression evaluates (left to right), to the same last bit; and compiled, a
    drive's parameters are read once here, not through the interpreter at every step
    (``MotorParameters`` is a plain-Python dataclass).
    """

    def __init__(self, p: MotorParameters, step: float):
        t = step
        self._speed_term = 2.0 - t * p.kfr / p.J  # A~22 but for the speeds' ratio
        self._current_term = 1.0 - t * p.R / p.L
        self._coupling = t * t * p.kE * p.kM / (p.L * p.J)

    def det(self, w_measured: float, w_planned: float) -> float:
        return self._current_term * (self._speed_term - w_planned / w_measured) + self._coupling
