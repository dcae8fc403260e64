"""The DC drive in the state space: eq. 2-5 and 20-23 of the paper.

State x = [I, omega, phi] (A, rad/s, rad), control u = U (V), load torque M (N*m).
The sign of M_H in row 2 is the one eq. 3 gives (``+``, as printed in eq. 22;
eq. 20 prints ``-``), and the first row of eq. 22 reads T*R/L and T*kE/L as
eq. 20 says (eq. 22 prints T*k/L for both); see shared/design/method.md.

This module holds the paper's matrices (the reference a reader checks against
the paper) and the closed form of det A~_k over arrays of steps (replay,
calibration, figure 1), in plain Python with numpy.  The per-step scalars the
daemon runs, compiled, are in ``core.model``; tests check that the two agree.
"""

from __future__ import annotations

import numpy as np

from .model import N_STATES, load_torque_from_plan
from .profile import MotorParameters


def continuous_matrices(
    p: MotorParameters, omega: float, load_torque: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C of eq. 20-21 at speed ``omega`` (non-zero) with load ``M_H``.

    Row 2 of A folds friction and load into one speed-dependent entry:
    -(kfr*omega + M_H)/(J*omega), which times omega gives eq. 3.
    """
    if omega == 0.0:
        raise ValueError("eq. 20 divides by omega: the continuous A is undefined at omega = 0")
    a = np.array(
        [
            [-p.R / p.L, -p.kE / p.L, 0.0],
            [p.kM / p.J, -(p.kfr * omega + load_torque) / (p.J * omega), 0.0],
            [0.0, 1.0, 0.0],
        ]
    )
    b = np.array([[1.0 / p.L], [0.0], [0.0]])
    c = np.eye(N_STATES)
    return a, b, c


def discrete_state_matrix(
    p: MotorParameters, step: float, w_measured: float, w_planned: float
) -> np.ndarray:
    """A~_k = E + T*A_k of eq. 4-5 and 22, with M_H(k) from eq. 23.

    ``w_measured`` is omega^(k), the measured speed (non-zero); ``w_planned``
    is omega*(k+1), the speed planned for the next step.
    """
    if w_measured == 0.0:
        raise ValueError("eq. 22 divides by the measured speed: undefined at omega^(k) = 0")
    m_h = load_torque_from_plan(p, step, w_measured, w_planned)
    t = step
    return np.array(
        [
            [1.0 - t * p.R / p.L, -t * p.kE / p.L, 0.0],
            [t * p.kM / p.J, 1.0 - t * (p.kfr * w_measured + m_h) / (p.J * w_measured), 0.0],
            [0.0, t, 1.0],
        ]
    )


def discrete_input_matrix(p: MotorParameters, step: float) -> np.ndarray:
    """B~ = T*B of eq. 5 (eq. 22 prints the column without T/L)."""
    return np.array([[step / p.L], [0.0], [0.0]])


def det_state_matrix_array(p: MotorParameters, step: float, w_measured, w_planned) -> np.ndarray:
    """det A~_k over arrays of steps; the same closed form as ``det_state_matrix``.

    Division by a zero speed follows IEEE rules here (+-inf or nan, no
    warning); ``criterion.evaluate_steps`` decides what such steps mean.
    """
    w_measured = np.asarray(w_measured, dtype=float)
    w_planned = np.asarray(w_planned, dtype=float)
    t = step
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a22 = 2.0 - t * p.kfr / p.J - w_planned / w_measured
    return (1.0 - t * p.R / p.L) * a22 + t * t * p.kE * p.kM / (p.L * p.J)


def det_state_matrix_squared(det_a):
    """det(A~_k * A~_k) = det(A~_k)^2, the second curve of the paper's SimInTech model."""
    return det_a * det_a
