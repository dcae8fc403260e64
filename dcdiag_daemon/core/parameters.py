"""Online estimates of the drive's parameters, and their change against the drive's own recent values.

Both equations of the model, in the windowed integral form of
``regression.Window``, are fitted by recursive least squares twice over the
same rows (``ParameterEstimate``, one class for both equations): a fast fit
(a memory of ``FAST_MEMORY`` s of learnt windows) that follows a change
within seconds, and a slow one (``SLOW_MEMORY`` s), the drive's recent
level.  Each estimate comes with its covariance, from rows weighted by the
inverse of the variance the channels' noise gives them (eq. 8), scaled up
by the fit's own residual variance where the rows scatter more than the
noise explains.  Both fits hold, and say "not excited", where the rows do
not tell the parameters apart (a cruise at one speed and current).

- ``ElectricalEstimate``: theta_e = [R, L, kE, U0] over rows of 10 ms.  U0 is
  a constant voltage, 0 on a healthy drive: it is where a current-sensor
  offset b shows (-R*b) and a speed-sensor offset o (-kE*o), instead of
  being smeared over R and kE (docs/signatures.md).
- ``MechanicalEstimate``: theta_m = [kM/J, kfr/J, M/J] over modulated rows
  of 50 ms (``regression.step_weights``: every speed reading of the window
  carries the acceleration, not only its two ends: 8 times the information
  of the end-point difference; friction is a small share of the torque).
  The load M is an unknown input that a cutting cycle switches on and off,
  so M/J is not a parameter of the drive but a random walk inside the fit
  (``LOAD_WALK_SHARE`` of the stall acceleration per second).  It is known
  where it was measured at rest and has not stepped since (``anchored``):
  there every row is learnt, the rows of a move once the next row at a
  constant plan shows that no load stepped within it (a load step and a
  change of friction, the same torque at one speed, are told apart by the
  move's rows: ``_stepped``); so a change of J is learnt from the first
  ramp after it, and kfr/J from the cruises at different speeds.  Where
  the load is not known, a row at a constant plan gives the load alone (a
  load step's transient accelerates the drive too, and would be read as
  kM/J), a commanded one is learnt with the load reopened first and its
  error clipped (``MechanicalEstimate._fit``).

A change is the fast estimate's departure from the level: the slow fit as
it was some seconds ago (``LEVEL_DELAY`` snapshots, one per
``LEVEL_SECONDS`` of learnt windows), in units of their combined standard
error.  An estimate's own ``changing`` (some |z| > ``CHANGE_SIGMAS``, a
normal variate beyond 6 sigma: 2e-9, until every |z| < ``SETTLED_SIGMAS``),
or ``hold`` set by the isolation (``core.isolation``) while it names a
cause, stops the slow fit learning: the level stays the one from before the
change, and the change stays seen while the fault persists.  A slow drift
(a winding warming up) moves both fits together: a trend, not a change.
"""

from __future__ import annotations

import math
from math import sqrt
from typing import Final

from .profile import DriveProfile
from .regression import DEFAULT_WINDOW, ChannelNoise, RecursiveLeastSquares, Window
from .sample import Sample, finite

FAST_MEMORY: Final = 1.0  # s of learnt windows: 100 electrical windows of 10 ms, lambda = 0.99
SLOW_MEMORY: Final = 10.0  # s: the drive's recent level
CHANGE_SIGMAS: Final = 6.0
SETTLED_SIGMAS: Final = 3.0  # a change seen ends where every |z| is back below this: hysteresis
INITIAL_SHARE: Final = 0.5  # the prior's standard deviation, as a share of each nominal value
LEVEL_SECONDS: Final = 1.0  # of learnt windows between two snapshots of the slow fit
LEVEL_DELAY: Final = 3  # the level is the slow fit as it was this many snapshots ago
MECHANICAL_WINDOW: Final = 5 * DEFAULT_WINDOW
LOAD_WALK_SHARE: Final = 0.001  # sigma of the load's random walk per s, a share of the stall acceleration
REGRESSION_FLOOR_SHARE: Final = 0.1
"""A row's readings are never counted as better than those at this share of full scale (I_max, w_max): see _noises."""
LOAD_STEP_SIGMAS: Final = 5.0  # a row this far from the prediction: the load stepped within it
INFORMED_SHARE: Final = 0.05  # kM/J known this well (a quarter of J's band of +-20 %): a load can be anchored
COUNTED_SIGMAS: Final = 3.0  # a mechanical row further off than this is left out of the fit's residual variance
PENDING_ROWS: Final = 40  # an anchored move's rows kept until a row at a constant plan tells whether its load stepped

R_INDEX: Final = 0
L_INDEX: Final = 1
KE_INDEX: Final = 2
OFFSET_INDEX: Final = 3  # U0 (V)
KM_J_INDEX: Final = 0
KFR_J_INDEX: Final = 1
LOAD_INDEX: Final = 2  # M/J
# how a mechanical row is learnt (MechanicalEstimate._fit): in full, with its error clipped, or the load alone
_CLEAN: Final = 0
_CLIPPED: Final = 1
_LOAD_ALONE: Final = 2
_REOPENED: Final = 3  # clipped, the load reopened to its prior first
# where the load stepped in an anchored move (MechanicalEstimate._stepped)
_NO_STEP: Final = 0
_STEP_AT_END: Final = 1
_STEP_AT_START: Final = 2


def _inflation(fit: RecursiveLeastSquares) -> float:
    """The factor the covariance takes where the rows scatter more than the noise explains (never below 1)."""
    v = fit.residual_variance
    return max(1.0, v) if finite(v) else 1.0


class ParameterEstimate:
    """A fast and a slow fit of one equation's rows; ``z`` and ``relative`` the change of the ``judged`` indices.

    A subclass says what a row is (``_row``), the variance its residual has at
    given parameters (``_variance``), and may refuse a row (``_admit``).
    """

    def __init__(self, nominal: list[float], prior_sd: list[float], window: Window, judged: tuple[int, ...]):
        self.nominal = nominal
        self.window = window
        prior = [sd * sd for sd in prior_sd]
        span = window.span
        self.fast = RecursiveLeastSquares(nominal, prior, max(0.5, 1.0 - span / FAST_MEMORY))
        self.slow = RecursiveLeastSquares(nominal, prior, max(0.5, 1.0 - span / SLOW_MEMORY))
        self.judged = judged
        self.floor = [0.0] * len(nominal)  # a variance each change's carries beyond the fits' (scale units)
        self.level = list(nominal)  # the values the fast fit is compared with
        self.level_covariance = [[prior[i] if i == j else 0.0 for j in range(len(prior))] for i in range(len(prior))]
        self._snapshots: list[list[float]] = []
        self._snapshot_covariances: list[list[list[float]]] = []  # each snapshot's covariance, as the fit had it
        self._since_snapshot = 0
        self._level_every = max(1, int(round(LEVEL_SECONDS / span)))
        self.changing = False
        self.hold = False  # set by the isolation while it names a cause: the slow fit keeps its level
        self.fresh = False  # whether the last step closed a window the fast fit learnt from
        self.learnt = 0  # windows the fast fit learnt from
        n = len(nominal)
        self.z = [math.nan] * n
        self.relative = [math.nan] * n
        self._phi: list[float] = [0.0] * n
        self._y = math.nan
        self._learnt_value = math.nan  # the value a fit learns: _y, or what _admit makes of it
        self._counted = True  # whether the row counts in the fit's residual variance: False where _admit clipped it

    def reset(self) -> None:
        self.window.reset()

    def update(self, sample: Sample) -> bool:
        """Feed one step; True when it closed a window and the fast fit learnt from it (excited)."""
        self.fresh = self._learn(sample)
        return self.fresh

    def _row(self) -> bool:
        """Set ``_phi`` and ``_y`` from the window just closed; False where it gives no row."""
        raise NotImplementedError

    def _variance(self, theta: list[float]) -> float:
        raise NotImplementedError

    def _admit(self, fit: RecursiveLeastSquares, variance: float) -> bool:
        """Whether ``fit`` learns the row, and what value (``_learnt_value``); a subclass may move its state first."""
        self._learnt_value = self._y
        self._counted = True
        return True

    def _load_alone_row(self) -> bool:
        """Whether the row just closed told only an unknown input: it advances the level's clock all the same."""
        return False

    def scale(self, index: int) -> float:
        """What a change of parameter ``index`` is measured in: its level (a relative change)."""
        return self.level[index]

    def _learn(self, sample: Sample) -> bool:
        if not self.window.push(sample.current, sample.speed, sample.voltage, sample.continuous):
            return False
        if not self._row():
            return False
        var_fast, var_slow = self._variance(self.fast.theta), self._variance(self.slow.theta)
        if not (var_fast > 0.0 and var_slow > 0.0):  # readings of exactly 0 at rest, no resolution known: no row
            return False
        return self._fit(var_fast, var_slow)

    def _fit(self, var_fast: float, var_slow: float) -> bool:
        """Both fits learn the row ``_phi``, ``_y`` (its residual's variance at each fit's theta given)."""
        fast, slow = self.fast, self.slow
        learnt = self._admit(fast, var_fast) and fast.update(self._phi, self._learnt_value, 1.0 / var_fast, self._counted)
        # a change stops the slow fit only once a level is there to measure it from: before, the fit settles
        if not ((self.changing or self.hold) and self.settled):
            if self._admit(slow, var_slow) and slow.update(self._phi, self._learnt_value, 1.0 / var_slow, self._counted) \
                    or self._load_alone_row():
                self._snapshot()
        if learnt:
            self.learnt += 1
            self._compare()
        return learnt

    def _snapshot(self) -> None:
        """Keep the slow fit's values of some seconds ago: the level a change is measured from.

        The slow fit itself moves towards a new value for the second or two a
        change takes to be seen; its values from before do not.
        """
        slow = self.slow
        inflation = _inflation(slow)
        self._since_snapshot += 1
        if self._since_snapshot >= self._level_every:
            self._since_snapshot = 0
            self._snapshots.append(list(slow.theta))
            self._snapshot_covariances.append([[v * inflation for v in row] for row in slow.covariance])
            if len(self._snapshots) > LEVEL_DELAY:
                del self._snapshots[0]
                del self._snapshot_covariances[0]
        if self.settled:
            self.level, self.level_covariance = self._snapshots[0], self._snapshot_covariances[0]
        else:
            self.level = list(slow.theta)
            self.level_covariance = [[v * inflation for v in row] for row in slow.covariance]

    @property
    def settled(self) -> bool:
        """Whether the level is the slow fit of LEVEL_DELAY snapshots ago: a change can be measured from it."""
        return len(self._snapshots) == LEVEL_DELAY

    def change_covariance(self, i: int, j: int) -> float:
        """Covariance of the changes of parameters i and j, each in units of its ``scale``.

        The level's is the slow fit's covariance when it was the level: a
        level taken before the rows told two parameters apart (kE from U0 at
        one speed) is that uncertain along them, however well the slow fit
        knows them since.
        """
        fast = self.fast
        c = fast.covariance[i][j] * _inflation(fast) + self.level_covariance[i][j]
        return c / (self.scale(i) * self.scale(j)) + (self.floor[i] if i == j else 0.0)

    def change(self, index: int) -> float:
        """The fast estimate's departure from the level, in units of the index's ``scale``."""
        return (self.fast.theta[index] - self.level[index]) / self.scale(index)

    def _compare(self) -> None:
        bound = SETTLED_SIGMAS if self.changing else CHANGE_SIGMAS
        changing = False
        for i in self.judged:
            var = self.change_covariance(i, i)
            self.relative[i] = self.change(i)
            self.z[i] = self.relative[i] / sqrt(var) if var > 0.0 else math.nan
            if abs(self.z[i]) > bound:
                changing = True
        self.changing = changing

    def standard_error(self, index: int) -> float:
        """The fast estimate's standard error of parameter ``index``, in units of its ``scale``."""
        fast = self.fast
        scale = self.scale(index)
        return sqrt(max(fast.covariance[index][index], 0.0) * _inflation(fast)) / abs(scale) if scale else math.nan


def _noises(profile: DriveProfile, current_resolution: float, speed_resolution: float) -> tuple[ChannelNoise,
                                                                                             ChannelNoise]:
    """The current and speed channels' noise: eq. 8, never below that of a reading at REGRESSION_FLOOR_SHARE of full scale.

    Eq. 8's noise is relative: a reading near 0 would claim to be nearly
    exact, and the windows at rest (I, omega, U near 0) would pin U0 = 0 with a
    weight thousands of times a moving window's, so that after a current-sensor
    offset the fit moves R (which the windows at rest cannot tell from U0) for
    seconds before U0 follows.  A channel of accuracy class h is no better
    than h of a tenth of its range near 0; the moving windows, whose readings
    are larger, keep their relative noise.
    """
    h, lim = profile.accuracy, profile.limits
    floor_i = math.hypot(h.current / 3.0 * REGRESSION_FLOOR_SHARE * lim.current, current_resolution / sqrt(12.0))
    floor_w = math.hypot(h.speed / 3.0 * REGRESSION_FLOOR_SHARE * lim.speed, speed_resolution / sqrt(12.0))
    return ChannelNoise(h.current, floor_i), ChannelNoise(h.speed, floor_w)


class ElectricalEstimate(ParameterEstimate):
    """R, L, kE and the constant voltage U0 of one drive, fast and slow."""

    def __init__(self, profile: DriveProfile, current_resolution: float = 0.0, speed_resolution: float = 0.0):
        m = profile.motor
        current, speed = _noises(profile, current_resolution, speed_resolution)
        window = Window(step=profile.step, current_noise=current, speed_noise=speed)
        # U0's prior: the voltage R*I_max, the offset of a current reading as large as the current limit
        super().__init__([m.R, m.L, m.kE, 0.0],
                         [INITIAL_SHARE * m.R, INITIAL_SHARE * m.L, INITIAL_SHARE * m.kE, m.R * profile.limits.current],
                         window, (R_INDEX, KE_INDEX, OFFSET_INDEX))
        # The rows at rest pin U0 far below what a current channel of class h can tell (h of its range, I_max):
        # an offset within h/3 * I_max is the sensor's own, not a change.
        self.floor[OFFSET_INDEX] = (profile.accuracy.current / 3.0 * profile.limits.current) ** 2

    def _row(self) -> bool:
        w, phi = self.window, self._phi
        phi[0], phi[1], phi[2] = w.electrical_regressors
        phi[3] = 1.0
        self._y = w.electrical_value
        return True

    def _variance(self, theta: list[float]) -> float:
        return self.window.electrical_variance(theta)

    def scale(self, index: int) -> float:
        """U0 in units of R: the current offset (A) that would explain it; the others relative."""
        return self.level[R_INDEX] if index == OFFSET_INDEX else self.level[index]


class MechanicalEstimate(ParameterEstimate):
    """kM/J, kfr/J and the load M/J of one drive, fast and slow; the load a random walk (module docstring)."""

    def __init__(self, profile: DriveProfile, current_resolution: float = 0.0, speed_resolution: float = 0.0):
        m = profile.motor
        current, speed = _noises(profile, current_resolution, speed_resolution)
        window = Window(MECHANICAL_WINDOW, profile.step, current, speed, modulated=True)
        a, b = m.kM / m.J, m.kfr / m.J
        stall = a * profile.limits.current  # the acceleration of the stall torque kM*I_max, rad/s^2
        self._load_prior = stall * stall
        walk = LOAD_WALK_SHARE * stall
        self._load_walk = walk * walk * window.span
        # kfr may be 0 in a profile: its prior then spans the friction a tenth of the stall torque gives at top speed
        friction_sd = INITIAL_SHARE * b if b > 0.0 else 0.1 * stall / profile.limits.speed
        super().__init__([a, b, 0.0], [INITIAL_SHARE * a, friction_sd, stall], window, (KM_J_INDEX, KFR_J_INDEX))
        self._plan_low = math.inf  # the planned speed's range over the open window
        self._plan_high = -math.inf
        self.commanded = True  # whether the plan moved within the last row (or no plan is known)
        self._at_rest = False  # whether the plan stood at 0 over the last row
        self.anchored = False  # whether the load is known: measured at rest, no step seen since (_fit)
        self._kind = _CLIPPED  # how _admit takes the row (_fit): _CLEAN, _CLIPPED, _REOPENED or _LOAD_ALONE
        self._memory_rows = int(round(FAST_MEMORY / window.span))
        self._pending: list[list[float]] = []  # an anchored move's rows: [phi_0, phi_1, phi_2, y, var_fast, var_slow]

    def update(self, sample: Sample) -> bool:
        if not sample.continuous:  # a gap: the load may have stepped unseen
            self._pending.clear()
            self.anchored = False
        p = sample.planned_speed
        if p < self._plan_low:
            self._plan_low = p
        if p > self._plan_high:
            self._plan_high = p
        return super().update(sample)

    def _row(self) -> bool:
        w, phi = self.window, self._phi
        phi[0], phi[1], phi[2] = w.mechanical_regressors
        self._y = w.mechanical_value
        low, high = self._plan_low, self._plan_high
        self._plan_low, self._plan_high = math.inf, -math.inf
        # a plan that moved by more than the speed reading can tell: the drive was told to accelerate
        noise = w.speed_noise.variance(0.0)
        self.commanded = not high >= low or (high - low) ** 2 > w.speed_noise.variance(high)
        self._at_rest = not self.commanded and high * high <= noise and low * low <= noise
        return True

    def _variance(self, theta: list[float]) -> float:
        return self.window.mechanical_variance(theta)

    def _fit(self, var_fast: float, var_slow: float) -> bool:
        """Learn the row, keep it until its move is known to have kept its load, or take the load alone from it.

        Once the fit knows kM/J (``_informed``), the load is known where it
        was measured at rest (the row reads it alone) and has not stepped
        since (``anchored``).  The rows of a move from there wait
        (``_pending``) for the next row at a constant plan: if that row
        agrees with the load (``_stepped``), none stepped in between and the
        move's rows are learnt in full, so that a change of J (the factor of
        every ramp's acceleration) is learnt from the first ramp after it;
        and while the load stays known, the rows at a constant plan are
        learnt in full too, so that kfr/J is learnt from cruises at different
        speeds (at one speed friction is a torque like a load: only a load
        known not to have stepped tells them apart).  If it does not agree,
        the load stepped in the move: at its end (a cut that starts where a
        ramp ends, a conveyor's next load) its rows are learnt clipped, as
        before the fit knew kM/J, but for the last, in which the step most
        likely fell; as it began (a jam let go) they are dropped.  Where the load is not known, a row at a constant plan
        gives the load alone and a commanded one is learnt at once with the
        load reopened first and its error clipped (``_admit``); so is a
        move's row from rest, with the load measured there, before the fit
        knows kM/J, which the step test needs.
        """
        informed = self._informed()
        if self.commanded:
            if self.anchored and informed:
                if len(self._pending) < PENDING_ROWS:
                    phi = self._phi
                    self._pending.append([phi[0], phi[1], phi[2], self._y, var_fast, var_slow])
                    return False
                self._learn_pending(_CLIPPED)  # a move too long to wait for: its load no longer known
                self._pending.clear()
                self.anchored = False
            self._kind = _CLIPPED if self.anchored else _REOPENED
        else:
            step = self._stepped(var_fast) if self.anchored and informed else _STEP_AT_END
            kept = step == _NO_STEP
            if step != _STEP_AT_START:  # a load that stepped as the move began spoilt every row of it
                self._learn_pending(_CLEAN if kept else _CLIPPED)
            self._pending.clear()
            self.anchored = kept or self._at_rest
            # at rest the row measures the load afresh
            self._kind = _CLEAN if kept and not self._at_rest else _LOAD_ALONE
        return super()._fit(var_fast, var_slow)

    def _informed(self) -> bool:
        """Whether the fast fit knows kM/J: within INFORMED_SHARE (one standard error, relative), from a memory
        full of rows (FAST_MEMORY s of learnt windows; a ramp's row and the load taken at the cruise before it
        claim to know it, whether or not the load stepped between)."""
        a = self.fast.theta[KM_J_INDEX]
        return (self.learnt >= self._memory_rows and a > 0.0
                and self.fast.covariance[KM_J_INDEX][KM_J_INDEX] <= (INFORMED_SHARE * a) ** 2)

    def _stepped(self, variance: float) -> int:
        """Whether, and where, the load stepped since the move's start, judged at the row just closed.

        ``_NO_STEP``: the row is within LOAD_STEP_SIGMAS of the fast fit's
        prediction, or its departure is a change of friction.  Otherwise a
        load step and a change of friction, the same torque at one speed,
        are told apart by the move's rows: a load that stepped at the move's
        end leaves them as predicted (``_STEP_AT_END``: a cut that starts
        where the ramp ends); one that stepped as the move began (a jam let
        go, a cut that starts with the move) shifts them all alike
        (``_STEP_AT_START``); a friction that changed shifts them in
        proportion to their speed.  The likeliest of the three (weighted
        least squares of the departures, one free size each) decides; a
        steady row with no move before it is a load step.
        """
        error, predicted = self._departure(self.fast, self._phi, self._y, variance)
        if error * error <= LOAD_STEP_SIGMAS * LOAD_STEP_SIGMAS * predicted:
            return _NO_STEP
        if not self._pending:
            return _STEP_AT_END
        departures = [(error, predicted, self._phi[1])]  # (departure, its variance, -mean omega)
        for row in self._pending:
            e, v = self._departure(self.fast, row, row[3], row[4])
            departures.append((e, v, row[1]))
        # each hypothesis's size by weighted least squares, then its misfit
        speed_fit = speed_norm = level_fit = level_norm = 0.0
        for e, v, minus_w in departures:
            speed_fit += e * -minus_w / v
            speed_norm += minus_w * minus_w / v
            level_fit += e / v
            level_norm += 1.0 / v
        d = speed_fit / speed_norm if speed_norm > 0.0 else 0.0
        c = level_fit / level_norm
        friction = start = end = 0.0
        for k, (e, v, minus_w) in enumerate(departures):
            friction += (e + d * minus_w) ** 2 / v
            start += (e - c) ** 2 / v
            if k > 0:  # the step at the end takes the row just closed whole
                end += e * e / v
        if friction < end and friction < start:
            return _NO_STEP
        return _STEP_AT_START if start < end else _STEP_AT_END

    def _learn_pending(self, kind: int) -> None:
        """Learn the pending rows, in order, as ``kind``; the row just closed is kept for its own turn.

        Learnt clipped (the load stepped somewhere in the move), the last row,
        in which the step most likely fell, is left out.
        """
        phi, y = list(self._phi), self._y
        rows = self._pending if kind == _CLEAN else self._pending[:-1]
        for row in rows:
            self._phi[0], self._phi[1], self._phi[2], self._y = row[0], row[1], row[2], row[3]
            self._kind = kind
            super()._fit(row[4], row[5])
        self._phi[0], self._phi[1], self._phi[2] = phi
        self._y = y

    def _admit(self, fit: RecursiveLeastSquares, variance: float) -> bool:
        """Walk the load; learn the row as its kind (``_fit``) says: in full, clipped, or the load alone.

        A row whose load is unknown reads (kM/J)*I = (kfr/J)*omega + M/J +
        (a load step's transient): with the load free to step (a cutting
        cycle, a conveyor) it cannot tell kM/J or kfr/J from the load (a load
        step at a cruise learnt as kM/J made the 100 W servo's kM/J fall by
        97 %), so it gives the load alone (``_load_alone``) and the fit does
        not learn (False).  Before the fit knows kM/J, a commanded row is
        learnt all the same, the first ones of a drive being all it has: with
        its error clipped to ``LOAD_STEP_SIGMAS`` (a load step within it then
        moves kM/J by about one standard error), and where the load is not
        known (a move that did not start from rest) with M/J reopened to its
        prior first, so that a load that stepped as the move began is taken
        by the load, not by kM/J or kfr/J.  A row more than COUNTED_SIGMAS
        off is not counted in the fit's residual variance: a change under
        way, or a load step, would swell it, and with it the covariance that
        measures the change, while the fit catches up (a row of the noise
        model is that far off 3 times in 1000).
        """
        p, kind = fit.covariance, self._kind
        p[LOAD_INDEX][LOAD_INDEX] += self._load_walk
        self._learnt_value = self._y
        self._counted = True
        if kind == _LOAD_ALONE:
            self._load_alone(fit, variance)
            return False
        # a commanded row without acceleration (its mean within LOAD_STEP_SIGMAS of the row's noise: a shaft
        # held by a jam, a plan the drive did not follow) tells the load alone, whatever the load was before it
        still = self._y * self._y <= LOAD_STEP_SIGMAS * LOAD_STEP_SIGMAS * variance
        if kind == _REOPENED or kind == _CLIPPED and still:
            for i in range(3):
                if i != LOAD_INDEX:
                    p[i][LOAD_INDEX] = p[LOAD_INDEX][i] = 0.0
            p[LOAD_INDEX][LOAD_INDEX] = self._load_prior
        error, predicted = self._departure(fit, self._phi, self._y, variance)
        self._counted = error * error <= COUNTED_SIGMAS * COUNTED_SIGMAS * predicted
        bound = LOAD_STEP_SIGMAS * sqrt(predicted)
        if kind != _CLEAN and abs(error) > bound:
            self._learnt_value = self._y - error + math.copysign(bound, error)
        return True

    @staticmethod
    def _departure(fit: RecursiveLeastSquares, phi: list[float], y: float, variance: float) -> tuple[float, float]:
        """A row's departure from ``fit``'s prediction (its regressors the first three of ``phi``, its value
        ``y``), and that departure's variance (the row's own ``variance`` plus the fit's uncertainty along it)."""
        p, theta = fit.covariance, fit.theta
        predicted = variance
        for i in range(3):
            for j in range(3):
                predicted += phi[i] * p[i][j] * phi[j]
        return y - (phi[0] * theta[0] + phi[1] * theta[1] + phi[2] * theta[2]), predicted

    def _load_alone_row(self) -> bool:
        """A row that gave the load alone: the level is the slow fit as it was LEVEL_DELAY * LEVEL_SECONDS of the
        drive's motion ago, not of its rarer learnt rows (the level's own covariance says how much it knew then)."""
        return self._kind == _LOAD_ALONE

    def _load_alone(self, fit: RecursiveLeastSquares, variance: float) -> None:
        """The load that explains the row at the fit's kM/J and kfr/J, with its covariance; those two unchanged.

        M/J = (phi_a*(kM/J) + phi_b*(kfr/J) - y) / -phi_c, a linear function of
        the two and of the row's noise: its variance and its covariance with
        them follow from theirs.
        """
        p, theta, phi = fit.covariance, fit.theta, self._phi
        c = -phi[LOAD_INDEX]
        theta[LOAD_INDEX] = (phi[0] * theta[0] + phi[1] * theta[1] - self._y) / c
        spread = variance
        for i in range(2):
            cov = (phi[0] * p[0][i] + phi[1] * p[1][i]) / c
            p[i][LOAD_INDEX] = p[LOAD_INDEX][i] = cov
            spread += phi[i] * (phi[0] * p[0][i] + phi[1] * p[1][i])
        p[LOAD_INDEX][LOAD_INDEX] = spread / (c * c)

    def load_torque(self, flux: float) -> tuple[float, float]:
        """The fast fit's load M (N*m) and its standard error, with kM = ``flux`` (kE from the electrical estimate).

        M = (M/J) * J and J = kM / (kM/J).
        """
        fast = self.fast
        a, c = fast.theta[KM_J_INDEX], fast.theta[LOAD_INDEX]
        if not a > 0.0:
            return math.nan, math.nan
        j = flux / a
        sd = sqrt(max(fast.covariance[LOAD_INDEX][LOAD_INDEX], 0.0) * _inflation(fast))
        return c * j, sd * abs(j)


def drive_parameters(electrical: ElectricalEstimate, mechanical: MechanicalEstimate | None) -> dict[str, float]:
    """The drive as the fast fits have it: R and kE (= kM) from the electrical fit; J = kM / (kM/J),
    kfr = (kfr/J) * J and the load M (``load_torque``) from the mechanical one, with kM = kE (the electrical
    fit's)."""
    kE = electrical.fast.theta[KE_INDEX]
    out = {"R": electrical.fast.theta[R_INDEX], "kE": kE}
    if mechanical is not None:
        a = mechanical.fast.theta[KM_J_INDEX]
        J = kE / a if a > 0.0 else math.nan
        out["J"] = J
        out["kfr"] = mechanical.fast.theta[KFR_J_INDEX] * J
        out["M"] = mechanical.load_torque(kE)[0]
    return out
