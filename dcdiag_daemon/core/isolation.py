"""Isolation: which fault explains the changes of the estimates and the symptoms (docs/signatures.md).

The change vector x = [dR/R, dkE/kE, U0/R (A), d(kM/J)/(kM/J), d(kfr/J)/(kfr/J)]
comes from the electrical and mechanical estimates (``core.parameters``),
with its covariance S (the two fits are independent: S is block diagonal).
Each hypothesis h is a direction d_h of x (its signature, derived in
docs/signatures.md); its size s_h and its statistic t_h are the weighted
least-squares fit of x along d_h, W = S^-1:

    s_h = d'Wx / d'Wd,    t_h = (d'Wx)^2 / d'Wd

t_h is the likelihood-ratio statistic of "x = s d_h + noise" against "no
change": chi-square with one degree of freedom under no change.  The best
hypothesis (the largest t_h, the smallest misfit x'Wx - t_h) is named where
t_h > CHANGE_SIGMAS^2 (36: a normal variate beyond 6 sigma, 2e-9 per window),
and stays named until its own t_h falls below SETTLED_SIGMAS^2 (9) in a
window in which an estimate learnt: the evidence that it is gone.  It is
revised where another hypothesis's t_h exceeds its own by CHANGE_SIGMAS^2
over CONFIRM_SECONDS (the mechanical fit follows a change later).  An
equation's changes count once its fit has a level (``settled``: some seconds
of excited motion after the start; the mechanical fit learns only where the
load is known or the plan accelerates the drive): until then they are unknown, and the
signatures are fitted to the other equation's alone.

Beside the estimates, the measuring-system check (kind 2, angle against
speed) is a symptom only the speed and angle channels give.  While it is
raised: a change of the estimates (any pattern) names the speed sensor (the
angle enters no estimate); without one, the state estimator's innovations
say whether the speed reading left the model: the current predicted from U
and the speed goes wrong (mean squared innovation beyond
CURRENT_INNOVATION_BOUND: SPEED_SENSOR).  A symptom that lasts
SENSOR_CONFIRM_SECONDS with neither sign is the angle's (POSITION_SENSOR).  A constant voltage U0 (an offset of a reading)
names the current sensor without that symptom, the speed sensor with it.

The load M (N*m, from the mechanical fit's M/J and J = kM/(kM/J), kM = kE)
is judged against what the profile allows (``allowed_load``): beyond it by
CHANGE_SIGMAS standard errors, an overload (LOAD).  A drop of J (the inertia
signature with s < 0) is a load that came off the shaft: lost load (LOAD);
a rise of J is INERTIA.  Friction is named only where it rises: wear and
a lack of lubrication raise it, and a drop of kfr/J alone is what a lost
load leaves while the fast fit's kM/J, learnt in ramps, catches up.
"""

from __future__ import annotations

import math
from math import sqrt
from typing import Final

from .decision import FaultKind, PlanConditions
from .estimator import StateEstimator
from .parameters import (CHANGE_SIGMAS, KE_INDEX, KFR_J_INDEX, KM_J_INDEX, OFFSET_INDEX, R_INDEX, SETTLED_SIGMAS,
                         ElectricalEstimate, MechanicalEstimate)
from .profile import DriveProfile
from .sample import Sample, finite

ALLOWED_LOAD_SHARE: Final = 0.5
"""The load a drive may carry, as a share of its stall torque kM*I_max: the rest of the current is the reserve it
needs to accelerate (the presets ramp at half the current-limited acceleration, core.trajectory) and to hold its
speed against the tolerance bands.  A load beyond it is an overload (docs/signatures.md)."""
CONFIRM_SECONDS: Final = 1.0
"""A hypothesis is named once it has been the significant best over this many seconds of learnt windows: the fast fit
follows a change along its least determined direction first (a step of kE moves R for a few hundred ms)."""
INNOVATION_MEMORY: Final = 100
"""Steps over which the state estimator's squared current innovations are averaged (a forgotten mean)."""
CURRENT_INNOVATION_BOUND: Final = 1.0 + CHANGE_SIGMAS * sqrt(2.0 / INNOVATION_MEMORY)
"""A mean of INNOVATION_MEMORY squared normalised innovations beyond this (chi-square / dof, 6 sigma) left the model:
the filter's process noise is drawn from the tolerance bands, so a serviceable drive stays below 1."""
SENSOR_CONFIRM_SECONDS: Final = 1.0
"""The measuring-system symptom names the angle after this long without a sign of the speed reading."""

UNKNOWN_VARIANCE: Final = 1e12
"""The variance given to the changes of an equation whose fit has no level yet: far beyond any relative change."""

# Components of the change vector: R, kE, the voltage offset U0 (the electrical estimate's), kM/J, kfr/J
N_CHANGES: Final = 5

# Hypotheses: a name (what moved, for the cause text) and a signature over the change vector
RESISTANCE_CHANGE: Final = 0
FLUX_CHANGE: Final = 1
FRICTION_CHANGE: Final = 2
INERTIA_CHANGE: Final = 3
CURRENT_GAIN: Final = 4
READING_OFFSET: Final = 5
SPEED_GAIN: Final = 6
# Lists, not tuples (never changed): compiled, a tuple of constants is built anew, its floats boxed, at each use
SIGNATURES: Final = [
    [1.0, 0.0, 0.0, 0.0, 0.0],  # R * (1 + s)
    [0.0, 1.0, 0.0, 1.0, 0.0],  # kE = kM * (1 + s): kE and kM/J alike
    [0.0, 0.0, 0.0, 0.0, 1.0],  # kfr * (1 + s)
    [0.0, 0.0, 0.0, -1.0, -1.0],  # J * (1 + s): kM/J and kfr/J by 1/(1 + s)
    [-1.0, 0.0, 0.0, -1.0, 0.0],  # current reading * (1 + s): R, L and kM/J by 1/(1 + s)
    [0.0, 0.0, -1.0, 0.0, 0.0],  # current reading + s (A): U0 = -R*s; a speed offset o: U0 = -kE*o
    [0.0, -1.0, 0.0, 1.0, 0.0],  # speed reading * (1 + s): kE by 1/(1 + s), kM/J by (1 + s)
]
HYPOTHESIS_NAMES: Final = ("R", "kE = kM", "kfr", "J", "current gain", "offset", "speed gain")
NO_HYPOTHESIS: Final = -1
_ELECTRICAL_CHANGES: Final = [R_INDEX, KE_INDEX, OFFSET_INDEX]  # the electrical estimate's indices of x[0:3]
_MECHANICAL_CHANGES: Final = [KM_J_INDEX, KFR_J_INDEX]  # the mechanical estimate's of x[3:5]
LOAD_HYPOTHESIS: Final = 7  # the overload: a load beyond the allowed
SENSOR_HYPOTHESIS: Final = 8  # the measuring-system symptom, told by the innovations


def allowed_load(profile: DriveProfile) -> float:
    """The largest load torque (N*m) a serviceable drive of ``profile`` carries: ALLOWED_LOAD_SHARE of kM*I_max."""
    return ALLOWED_LOAD_SHARE * profile.motor.kM * profile.limits.current


def _factor(matrix: list[list[float]]) -> tuple[list[list[float]], list[int]] | None:
    """``matrix`` taken apart once by Gaussian elimination with partial pivoting, for ``_solve`` with several
    right-hand sides: the eliminated rows (the multipliers below the diagonal) and the rows' order; None
    where the matrix is singular."""
    n = len(matrix)
    a = [list(row) for row in matrix]
    order = list(range(n))
    for col in range(n):
        pivot, largest = col, abs(a[col][col])
        for r in range(col + 1, n):
            if abs(a[r][col]) > largest:
                pivot, largest = r, abs(a[r][col])
        if not largest > 0.0:
            return None
        a[col], a[pivot] = a[pivot], a[col]
        order[col], order[pivot] = order[pivot], order[col]
        for r in range(col + 1, n):
            f = a[r][col] / a[col][col]
            row, pivot_row = a[r], a[col]
            for c in range(col + 1, n):
                row[c] = row[c] - f * pivot_row[c]
            row[col] = f
    return a, order


def _solve(factored: tuple[list[list[float]], list[int]], vector: list[float]) -> list[float]:
    """matrix^-1 vector, ``factored`` being ``_factor(matrix)``: the same operations, in the same order, as
    eliminating the matrix with ``vector`` beside it, so the same result to the last bit."""
    a, order = factored
    n = len(order)
    # Forward, a row at a time: row r takes its updates from the rows above in their order (col = 0, 1, ...),
    # as eliminating column by column gives them, but in a local (compiled, a C double) and written once.
    y = [0.0] * n
    for r in range(n):
        row = a[r]
        value = vector[order[r]]
        for col in range(r):
            value = value - row[col] * y[col]
        y[r] = value
    out = [0.0] * n
    for r in range(n - 1, -1, -1):
        row = a[r]
        total = 0.0
        for c in range(r + 1, n):
            total += row[c] * out[c]
        out[r] = (y[r] - total) / row[r]
    return out


class Isolation:
    """The named cause of one drive, updated each step after the generic detectors judged it.

    ``named`` is the kind a cause detector raises (or None), ``fresh`` whether
    this step brought evidence (an estimate learnt, or the sensor symptom was
    judged), ``size`` and ``uncertainty`` (2 sigma) the named change,
    ``condition`` the plan's condition (``PlanConditions``) of the last step
    that brought evidence: the one the cause kinds' judgements carry.
    """

    def __init__(self, profile: DriveProfile, electrical: ElectricalEstimate, mechanical: MechanicalEstimate,
                 estimator: StateEstimator | None):
        self.electrical = electrical
        self.mechanical = mechanical
        self.estimator = estimator
        self.allowed_load = allowed_load(profile)
        self.changes = [math.nan] * N_CHANGES
        self.statistics = [math.nan] * len(SIGNATURES)
        self.sizes = [math.nan] * len(SIGNATURES)
        self.hypothesis = NO_HYPOTHESIS
        self._candidate = NO_HYPOTHESIS
        self._confirmed = 0.0  # s of learnt windows the candidate has been the significant best
        self.named: FaultKind | None = None
        self.fresh = False
        self._symptom_age = 0.0
        self.size = math.nan
        self.uncertainty = math.nan
        self.load = math.nan
        self.load_sd = math.nan
        self._forget = 1.0 - 1.0 / INNOVATION_MEMORY
        self.current_innovation = 0.0  # forgotten mean of the squared normalised current innovations
        self._symptom_since = math.nan  # when the measuring-system symptom began
        self._conditions = PlanConditions(profile)
        self._planned_before = math.nan  # omega*(k), from the step before; nan after a gap
        self.condition = 0

    def update(self, sample: Sample, sensor_symptom: bool) -> None:
        """This step (its estimates already updated) and whether the measuring-system check is raised."""
        time, planned = sample.time, sample.planned_speed
        before = self._planned_before if sample.continuous else math.nan
        self._planned_before = planned
        e = self.estimator
        if e is not None and e.valid and finite(e.nu_current):
            f = self._forget
            self.current_innovation = f * self.current_innovation + (1.0 - f) * e.nu_current * e.nu_current
        if not sensor_symptom:
            self._symptom_since = math.nan
        elif math.isnan(self._symptom_since):
            self._symptom_since = time
        self._symptom_age = time - self._symptom_since if sensor_symptom else 0.0
        learnt = self.electrical.fresh or self.mechanical.fresh
        self.fresh = learnt or sensor_symptom
        if not self.fresh:
            return
        self.condition = self._conditions.of(planned if math.isnan(before) else before, planned)
        span = 0.0
        if learnt:
            self._fit()
            span = self.electrical.window.span if self.electrical.fresh else 0.0
        self._decide(sensor_symptom, learnt, span)
        hold = self.named is not None
        self.electrical.hold = hold
        self.mechanical.hold = hold

    def _fit(self) -> None:
        # Once per learnt window (setup.py compiles it): loops over ints and the module's lists, no
        # generator; the sums keep the order of sum(): the results are those of sum() and all() to the last bit.
        el, me = self.electrical, self.mechanical
        x = self.changes
        el_idx, me_idx = _ELECTRICAL_CHANGES, _MECHANICAL_CHANGES
        for a in range(3):
            x[a] = el.change(el_idx[a])
        for a in range(2):
            x[3 + a] = me.change(me_idx[a])
        # a change is measured from the drive's own level: an equation whose fit has none yet says nothing
        # (its components unknown: the signatures are fitted to the other's), neither has one: nothing is judged
        self.load, self.load_sd = me.load_torque(el.fast.theta[KE_INDEX])
        el_settled, me_settled = el.settled, me.settled
        for k in range(N_CHANGES):
            if not (el_settled if k < 3 else me_settled):
                x[k] = 0.0
        known = el_settled or me_settled
        for k in range(N_CHANGES):
            if not finite(x[k]):
                known = False
                break
        hypotheses = len(SIGNATURES)
        if not known:
            self.statistics = [math.nan] * hypotheses
            return
        # the covariance only where something is judged: not before either fit has a level (the first seconds of
        # excited motion, as in the pipeline benchmark, which feeds drives from their start)
        cov = [[0.0] * N_CHANGES for _ in range(N_CHANGES)]
        for a in range(3):
            for b in range(3):
                cov[a][b] = el.change_covariance(el_idx[a], el_idx[b])
        for a in range(2):
            for b in range(2):
                cov[3 + a][3 + b] = me.change_covariance(me_idx[a], me_idx[b])
        for k in range(N_CHANGES):
            if not (el_settled if k < 3 else me_settled):
                for j in range(N_CHANGES):
                    cov[k][j] = 0.0
                    cov[j][k] = 0.0
                cov[k][k] = UNKNOWN_VARIANCE
        factored = _factor(cov)  # once: eight right-hand sides
        if factored is None:  # singular
            for h in range(hypotheses):
                self.sizes[h] = self.statistics[h] = math.nan
            return
        wx = _solve(factored, x)
        for h in range(hypotheses):
            d = SIGNATURES[h]
            wd = _solve(factored, d)
            dwd = 0.0
            dwx = 0.0
            for i in range(N_CHANGES):
                dwd += d[i] * wd[i]
            for i in range(N_CHANGES):
                dwx += d[i] * wx[i]
            if dwd > 0.0 and finite(dwx):
                self.sizes[h] = dwx / dwd
                self.statistics[h] = dwx * dwx / dwd
            else:
                self.sizes[h] = self.statistics[h] = math.nan

    def _overloaded(self, bound: float) -> bool:
        return self.load_sd > 0.0 and (abs(self.load) - self.allowed_load) > bound * self.load_sd

    def _confirm(self, hypothesis: int, span: float) -> bool:
        """Whether ``hypothesis``, significant this step, has been so for CONFIRM_SECONDS of learnt windows."""
        if hypothesis != self._candidate:
            self._candidate, self._confirmed = hypothesis, 0.0
        self._confirmed += span
        return self._confirmed >= CONFIRM_SECONDS

    def _decide(self, sensor_symptom: bool, learnt: bool, span: float) -> None:
        best, best_t = NO_HYPOTHESIS, 0.0
        for h, t in enumerate(self.statistics):
            if h == FRICTION_CHANGE and not self.sizes[h] > 0.0:
                continue  # friction rises with wear; a drop of kfr/J alone is another fault's trace (a lost load's)
            if t > best_t:
                best, best_t = h, t
        current = self.hypothesis
        if current >= 0 and current < len(SIGNATURES):
            kept = self.statistics[current] > SETTLED_SIGMAS * SETTLED_SIGMAS or not learnt
        elif current == LOAD_HYPOTHESIS:
            kept = self._overloaded(SETTLED_SIGMAS) or not learnt
        elif current == SENSOR_HYPOTHESIS:
            kept = sensor_symptom
        else:
            kept = False
        if not kept:
            current = NO_HYPOTHESIS
            if self._overloaded(CHANGE_SIGMAS):  # a fact, not a pattern: named without confirmation
                candidate = LOAD_HYPOTHESIS
            elif best_t > CHANGE_SIGMAS * CHANGE_SIGMAS:
                candidate = best
            elif sensor_symptom and (self.current_innovation > CURRENT_INNOVATION_BOUND
                                     or self._symptom_age >= SENSOR_CONFIRM_SECONDS):
                candidate = SENSOR_HYPOTHESIS
            else:
                candidate = NO_HYPOTHESIS
            if candidate == NO_HYPOTHESIS:
                self._candidate, self._confirmed = NO_HYPOTHESIS, 0.0
            elif candidate in (SENSOR_HYPOTHESIS, LOAD_HYPOTHESIS) or self._confirm(candidate, span):
                current = candidate
        elif 0 <= current < len(SIGNATURES) and learnt:
            # revised where another signature explains the changes better by CHANGE_SIGMAS^2 (the likelihood ratio
            # of the two): the mechanical fit, learning where the load is known, follows a change seconds after the
            # electrical, and until it does an R that moved alone and a current gain look alike
            if best >= 0 and best != current and best_t - self.statistics[current] > CHANGE_SIGMAS * CHANGE_SIGMAS:
                if self._confirm(best, span):
                    current = best
            else:
                self._candidate, self._confirmed = NO_HYPOTHESIS, 0.0
        self.hypothesis = current
        self.named = self._kind(current, sensor_symptom)
        if 0 <= current < len(SIGNATURES):
            size = self.sizes[current]
            precision = self.statistics[current] / (size * size) if size else math.nan  # d'Wd: 1 / var(s)
            self.size = size
            self.uncertainty = 2.0 / sqrt(precision) if precision > 0.0 else math.nan
        elif current == LOAD_HYPOTHESIS:
            self.size = self.load
            self.uncertainty = 2.0 * self.load_sd
        else:
            self.size = self.uncertainty = math.nan

    def _kind(self, hypothesis: int, sensor_symptom: bool) -> FaultKind | None:
        if hypothesis == NO_HYPOTHESIS:
            return None
        if hypothesis == LOAD_HYPOTHESIS:
            return FaultKind.LOAD
        if hypothesis == SENSOR_HYPOTHESIS:
            speed = self.current_innovation > CURRENT_INNOVATION_BOUND
            return FaultKind.SPEED_SENSOR if speed else FaultKind.POSITION_SENSOR
        if sensor_symptom:  # the estimates moved and the angle disagrees with the speed: the speed reading
            return FaultKind.SPEED_SENSOR
        if hypothesis == RESISTANCE_CHANGE:
            return FaultKind.RESISTANCE
        if hypothesis == FLUX_CHANGE:
            return FaultKind.FLUX
        if hypothesis == FRICTION_CHANGE:
            return FaultKind.FRICTION
        if hypothesis == INERTIA_CHANGE:
            return FaultKind.INERTIA if self.sizes[hypothesis] > 0.0 else FaultKind.LOAD
        if hypothesis == SPEED_GAIN:
            return FaultKind.SPEED_SENSOR
        return FaultKind.CURRENT_SENSOR  # its gain, or an offset without the speed's symptom

    def cause(self) -> str:
        """What moved, in words: 'R +23 % +- 4 % (2 sigma)'."""
        h = self.hypothesis
        if h == LOAD_HYPOTHESIS:
            kind = "overload" if abs(self.load) > self.allowed_load else "load"
            return (f"{kind}: load {abs(self.load):.3g} N*m +- {self.uncertainty:.2g} N*m (2 sigma), "
                    f"allowed {self.allowed_load:.3g} N*m")
        if h == SENSOR_HYPOTHESIS:
            which = "speed" if self.named == FaultKind.SPEED_SENSOR else "angle"
            return (f"the {which} reading left the model (mean squared current innovation "
                    f"{self.current_innovation:.3g}, bound {CURRENT_INNOVATION_BOUND:.3g})")
        if h < 0:
            return ""
        name = HYPOTHESIS_NAMES[h]
        if h == READING_OFFSET:
            channel = "speed" if self.named == FaultKind.SPEED_SENSOR else "current"
            return f"{channel} offset: U0 = {-self.size * self.electrical.level[R_INDEX]:+.3g} V " \
                   f"(as a current offset {self.size:+.3g} A +- {self.uncertainty:.2g} A, 2 sigma)"
        if h == INERTIA_CHANGE and self.size < 0.0:
            name = "lost load: J"
        text = f"{name} {self.size * 100:+.0f} % +- {self.uncertainty * 100:.2g} % (2 sigma"
        el = self.electrical
        if h == RESISTANCE_CHANGE:
            return text + f"; {el.level[R_INDEX]:.4g} -> {el.fast.theta[R_INDEX]:.4g} ohm)"
        if h == FLUX_CHANGE:
            return text + f"; {el.level[KE_INDEX]:.4g} -> {el.fast.theta[KE_INDEX]:.4g} V*s/rad)"
        return text + ")"
