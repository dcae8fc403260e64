"""The criteria over numpy arrays: the rank criterion (eq. 7) and eq. 19 over many steps.

Plain Python with numpy, not compiled: replay, calibration and the tests
judge whole arrays of steps here, with the verdicts of the table in
``core.criterion``, whose ``Criterion`` judges one step at a time on the
daemon's per-step path.
"""

from __future__ import annotations

import numpy as np

from .criterion import Criterion, Verdict
from .model import N_STATES
from .model_arrays import det_state_matrix_array

RANK_RTOL = 1e-9
"""Eq. 7 counts a singular value as non-zero when it exceeds RANK_RTOL times the largest."""


def observability_matrix(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """[C^T, A^T C^T, (A^T)^2 C^T, ..., (A^T)^(n-1) C^T] of eq. 7."""
    a = np.asarray(a, dtype=float)
    c = np.asarray(c, dtype=float)
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"state matrix A must be square; got shape {a.shape}")
    if c.ndim != 2 or c.shape[1] != n:
        raise ValueError(f"measurement matrix C must have {n} columns; got shape {c.shape}")
    blocks = [c.T]
    for _ in range(n - 1):
        blocks.append(a.T @ blocks[-1])
    return np.hstack(blocks)


def observability_rank(a: np.ndarray, c: np.ndarray, rtol: float = RANK_RTOL) -> int:
    """The rank of eq. 7, counting singular values above rtol * the largest."""
    s = np.linalg.svd(observability_matrix(a, c), compute_uv=False)
    if s.size == 0 or s[0] == 0.0:
        return 0
    return int(np.count_nonzero(s > rtol * s[0]))


def rank_criterion(a: np.ndarray, c: np.ndarray, rtol: float = RANK_RTOL) -> bool:
    """Eq. 7: the drive is observable / identifiable at this step when the rank is n."""
    return observability_rank(a, c, rtol) == np.asarray(a).shape[0]


def verdicts(criterion: Criterion, w_measured, w_planned, w_planned_before=None) -> np.ndarray:
    """The verdicts of many steps, as an int8 array of ``Verdict`` values; agrees with ``Criterion.verdict``.

    ``w_planned_before`` defaults to ``w_planned``, as for ``Criterion.verdict``
    (use ``previous_plan`` for consecutive steps).
    """
    w = np.asarray(w_measured, dtype=float)
    w_star = np.asarray(w_planned, dtype=float)
    before = w_star if w_planned_before is None else np.asarray(w_planned_before, dtype=float)
    moving = np.abs(w) >= criterion.omega_min
    commanded = np.abs(w_star) >= criterion.omega_min
    reversal = moving & commanded & ((w > 0.0) != (w_star > 0.0))
    out = np.full(np.broadcast(w, w_star, before).shape, Verdict.EVALUATED, dtype=np.int8)
    out[reversal] = Verdict.REVERSAL
    out[~moving & commanded] = Verdict.STALLED
    out[~moving & commanded & ~(np.abs(before) >= criterion.omega_min)] = Verdict.STARTING
    out[~moving & ~commanded] = Verdict.STANDSTILL
    out[~(np.isfinite(w) & np.isfinite(w_star))] = Verdict.INVALID
    return out


def evaluate_array(criterion: Criterion, w_measured, w_planned,
                   w_planned_before=None) -> tuple[np.ndarray, np.ndarray]:
    """(verdicts, eq. 19 values) of many steps; agrees with ``Criterion.evaluate`` step by step."""
    step_verdicts = verdicts(criterion, w_measured, w_planned, w_planned_before)
    det_a = det_state_matrix_array(criterion.motor, criterion.step, w_measured, w_planned)
    with np.errstate(over="ignore", invalid="ignore"):  # only where not EVALUATED
        values = np.where(step_verdicts == Verdict.EVALUATED, det_a**N_STATES * criterion.det_c, np.nan)
    values[step_verdicts == Verdict.STALLED] = -np.inf
    return step_verdicts, values


def previous_plan(w_planned: np.ndarray) -> np.ndarray:
    """omega*(k) for each step k of consecutive steps along the last axis; the first takes its own."""
    w_planned = np.asarray(w_planned, dtype=float)
    return np.concatenate([w_planned[..., :1], w_planned[..., :-1]], axis=-1)


def window_minimum(values: np.ndarray, window: int) -> np.ndarray:
    """The minimum of eq. 19 over each run of ``window`` consecutive judged values.

    Element j is min(values[j : j + window]); the input holds judged steps only.
    """
    values = np.asarray(values, dtype=float)
    if window < 1:
        raise ValueError(f"window must be at least 1 step; got {window}")
    if values.size < window:
        return np.empty(0)
    return np.lib.stride_tricks.sliding_window_view(values, window).min(axis=-1)
