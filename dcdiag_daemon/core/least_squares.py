"""Batch least squares over the rows of a whole log, with covariance and 95 % intervals.

The rows are those of ``core.regression`` (one definition, shared with the
online estimator); this module fits them all at once, with numpy, off the
per-step path.

A row's weight is the inverse variance of its error, where that is known
(``regression.electrical_variance``, ``mechanical_variance``): a reading's
noise is relative to the reading (eq. 8), so a row at speed is noisier than
one at rest, and the plain fit would give them equal say.  The covariance of
theta is (Phi^T W Phi)^-1 times the normalised residual variance s^2: s is 1
when the rows fit as well as the channels' accuracies allow, and larger
when they fit worse (a model error, a fault), which widens the intervals
with it.  A weighted fit whose s comes out below 1 keeps s = 1: the rows'
variances are partly bounds (the trapezoid's error, a rounding shared by
many windows, counted in each), so a residual smaller than they allow says
that they are generous on average, not that every reading is better than
its accuracy; an unweighted fit (no variances) scales by s^2 as it comes.
Directions of theta that the rows do not determine (a singular value of the
column-scaled Phi below ``RANK_RTOL`` of the largest) get an infinite
variance on every parameter they involve, never a made-up number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RANK_RTOL = 1e-8
"""A singular value of the column-scaled weighted regressor matrix counts as zero below this share of the largest."""
CONFIDENCE = 0.95


def t_quantile(p: float, dof: float) -> float:
    """The p-quantile of Student's t with ``dof`` degrees of freedom (p > 1/2).

    Exact for 1 and 2 degrees of freedom; beyond, the Cornish-Fisher
    expansion of Abramowitz & Stegun 26.7.5 about the normal quantile,
    within 4e-3 of the tables at 3 degrees of freedom, 1e-3 from 4 on, exact in the limit.
    """
    if not 0.5 < p < 1.0 or not dof >= 1.0:
        raise ValueError(f"t_quantile needs 1/2 < p < 1 and dof >= 1; got p={p}, dof={dof}")
    if dof == 1.0:
        return math.tan(math.pi * (p - 0.5))
    if dof == 2.0:
        return (2.0 * p - 1.0) / math.sqrt(2.0 * p * (1.0 - p))
    from statistics import NormalDist

    z = NormalDist().inv_cdf(p)
    g1 = (z**3 + z) / 4.0
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96.0
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384.0
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160.0
    return z + g1 / dof + g2 / dof**2 + g3 / dof**3 + g4 / dof**4


@dataclass(frozen=True)
class Fit:
    """theta of values = regressors @ theta + e over ``rows`` rows.

    ``covariance`` has inf on the diagonal of a parameter the rows do not
    determine; ``residual_rms`` is the rms of the plain residuals (the
    units of the values), ``normalised_rms`` that of the residuals divided
    by their standard deviations (1 when the channels' noise explains the
    misfit; nan for an unweighted fit).
    """

    theta: np.ndarray
    covariance: np.ndarray
    rows: int
    residual_rms: float
    normalised_rms: float
    residuals: np.ndarray

    @property
    def standard_errors(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    def half_widths(self, confidence: float = CONFIDENCE) -> np.ndarray:
        """Half-widths of the two-sided ``confidence`` intervals (Student's t on rows - parameters)."""
        dof = self.rows - self.theta.size
        if dof < 1:
            return np.full(self.theta.size, math.inf)
        return t_quantile(0.5 + confidence / 2.0, float(dof)) * self.standard_errors


def fit(regressors, values, variances=None) -> Fit:
    """Weighted least squares of ``values`` (m,) on ``regressors`` (m, n); ``variances`` (m,) of each row's error.

    Rows with a non-finite entry are left out.  Raises ValueError when
    fewer rows than parameters remain.
    """
    phi = np.asarray(regressors, dtype=float)
    y = np.asarray(values, dtype=float)
    if phi.ndim != 2 or y.shape != (phi.shape[0],):
        raise ValueError(f"regressors must be (m, n) and values (m,); got {phi.shape} and {y.shape}")
    weighted = variances is not None
    var = np.ones_like(y) if variances is None else np.asarray(variances, dtype=float)
    keep = np.isfinite(phi).all(axis=1) & np.isfinite(y) & np.isfinite(var) & (var > 0.0)
    phi, y, var = phi[keep], y[keep], var[keep]
    m, n = phi.shape
    if m < n:
        raise ValueError(f"a fit of {n} parameters needs at least {n} rows; got {m}")
    root_w = 1.0 / np.sqrt(var)
    a, b = phi * root_w[:, None], y * root_w
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0.0] = 1.0
    u, s, vt = np.linalg.svd(a / scale, full_matrices=False)
    kept = s > RANK_RTOL * s.max() if s.size and s.max() > 0.0 else np.zeros(n, dtype=bool)
    inverse = np.where(kept, 1.0 / np.where(kept, s, 1.0), 0.0)
    theta = (vt.T * inverse) @ (u.T @ b) / scale
    normalised = b - a @ theta
    dof = m - int(kept.sum())
    s2 = float(normalised @ normalised) / dof if dof > 0 else math.nan
    if weighted:  # the variances are the least error the readings have: a closer fit narrows nothing
        s2 = max(s2, 1.0)
    covariance = ((vt.T * inverse**2) @ vt) / np.outer(scale, scale) * s2
    undetermined = (np.abs(vt[~kept]) > 1e-6).any(axis=0)  # parameters in a null direction
    covariance[undetermined, :] = covariance[:, undetermined] = math.nan
    covariance[undetermined, undetermined] = math.inf
    residuals = y - phi @ theta
    return Fit(theta=theta, covariance=covariance, rows=m,
               residual_rms=float(np.sqrt(np.mean(residuals**2))),
               normalised_rms=float(np.sqrt(np.mean(normalised**2))) if weighted else math.nan,
               residuals=residuals)
