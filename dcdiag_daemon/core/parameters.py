"""Online estimates of the drive's parameters, and a change of them against the drive's own recent values.

The electrical equation (eq. 2) in its windowed integral form
(``regression.Window``) is fitted by recursive least squares twice over the
same rows: a fast fit (``FAST_FORGETTING``: a memory of about a second of
windows) that follows a change within seconds, and a slow one
(``SLOW_FORGETTING``: tens of seconds), the drive's recent level.  Each
estimate comes with its covariance, from rows weighted by the inverse of
the variance the channels' noise gives them (eq. 8), scaled up by the
fit's own residual variance where the rows scatter more than the noise
explains.  Both fits hold, and say "not excited", where the rows do not
tell R, L and kE apart (a cruise at one speed and current).

A change of R or kE is the fast estimate's departure from the level: the
slow fit as it was some seconds ago (``LEVEL_DELAY`` snapshots of
``LEVEL_EVERY`` learnt windows), in units of their combined standard error: |z| > ``CHANGE_SIGMAS`` fails a
window (a normal variate beyond 6 sigma: 1e-9).  A change is seen from then
until every |z| is below ``SETTLED_SIGMAS``; while it is seen, the
slow fit stops learning, so that it keeps the level from before the change
and the alarm stays raised while the fault persists; it clears only when
the fast estimate, in excited motion, is back at that level.  A slow drift
(a winding warming up) moves both fits together: a trend, not a change.
The value of a judgement is the relative change (0.23 for R +23 %).

Only the electrical equation is judged here: the mechanical one (kM/J,
kfr/J and the load M/J) carries the load, an unknown input that a cutting
cycle switches on and off, and its estimates are shown, not judged.
"""

from __future__ import annotations

import math
from math import sqrt
from typing import Final

from .profile import DriveProfile
from .regression import ChannelNoise, RecursiveLeastSquares, Window
from .sample import Sample

FAST_FORGETTING: Final = 0.99  # about 100 windows: 1 s of 10 ms windows
SLOW_FORGETTING: Final = 0.999  # about 1000 windows: 10 s
CHANGE_SIGMAS: Final = 6.0
SETTLED_SIGMAS: Final = 3.0  # a change seen ends where every |z| is back below this: hysteresis
R_INDEX: Final = 0
KE_INDEX: Final = 2
INITIAL_SHARE: Final = 0.5  # the prior's standard deviation, as a share of each nominal value
LEVEL_EVERY: Final = 100  # learnt windows between two snapshots of the slow fit (1 s of excited motion)
LEVEL_DELAY: Final = 3  # the level is the slow fit as it was this many snapshots ago


class ElectricalEstimate:
    """R, L, kE of one drive, fast and slow; ``change(index)`` the judgement of one parameter."""

    def __init__(self, profile: DriveProfile, current_resolution: float = 0.0, speed_resolution: float = 0.0):
        m, h = profile.motor, profile.accuracy
        self.nominal = (m.R, m.L, m.kE)
        prior = [(INITIAL_SHARE * v) ** 2 for v in self.nominal]
        self.window = Window(step=profile.step,
                             current_noise=ChannelNoise(h.current, current_resolution / sqrt(12.0)),
                             speed_noise=ChannelNoise(h.speed, speed_resolution / sqrt(12.0)))
        self.fast = RecursiveLeastSquares(self.nominal, prior, FAST_FORGETTING)
        self.slow = RecursiveLeastSquares(self.nominal, prior, SLOW_FORGETTING)
        self.level = list(self.nominal)  # R, L, kE the fast fit is compared with
        self._snapshots: list[list[float]] = []
        self._since_snapshot = 0
        self.changing = False
        self.fresh = False  # whether the last step closed a window the fits learnt from
        self.z = [math.nan, math.nan, math.nan]
        self.relative = [math.nan, math.nan, math.nan]

    def reset(self) -> None:
        self.window.reset()

    def update(self, sample: Sample) -> bool:
        """Feed one step; True when it closed a window and the fits learnt from it (excited)."""
        self.fresh = self._learn(sample)
        return self.fresh

    def _learn(self, sample: Sample) -> bool:
        window = self.window
        if not window.push(sample.current, sample.speed, sample.voltage, sample.continuous):
            return False
        phi, y = window.electrical_regressors, window.electrical_value
        var_fast, var_slow = window.electrical_variance(self.fast.theta), window.electrical_variance(self.slow.theta)
        if not (var_fast > 0.0 and var_slow > 0.0):  # readings of exactly 0 at rest, no resolution known: no row
            return False
        learnt = self.fast.update(phi, y, 1.0 / var_fast)
        if not self.changing:
            self.slow.update(phi, y, 1.0 / var_slow)
            self._snapshot(learnt)
        if learnt:
            self._compare()
        return learnt

    def _snapshot(self, learnt: bool) -> None:
        """Keep the slow fit's values of some seconds ago: the level a change is measured from.

        The slow fit itself moves towards a new value for the second or two a
        change takes to be seen; its values from before do not.
        """
        if not learnt:
            return
        self._since_snapshot += 1
        if self._since_snapshot >= LEVEL_EVERY:
            self._since_snapshot = 0
            self._snapshots.append(list(self.slow.theta))
            if len(self._snapshots) > LEVEL_DELAY:
                del self._snapshots[0]
        self.level = self._snapshots[0] if len(self._snapshots) == LEVEL_DELAY else list(self.slow.theta)

    def _compare(self) -> None:
        fast, slow = self.fast, self.slow
        inflate_fast = max(1.0, fast.residual_variance) if math.isfinite(fast.residual_variance) else 1.0
        inflate_slow = max(1.0, slow.residual_variance) if math.isfinite(slow.residual_variance) else 1.0
        bound = SETTLED_SIGMAS if self.changing else CHANGE_SIGMAS
        changing = False
        for i in (R_INDEX, KE_INDEX):
            level = self.level[i]
            var = fast.covariance[i][i] * inflate_fast + slow.covariance[i][i] * inflate_slow
            self.z[i] = (fast.theta[i] - level) / sqrt(var) if var > 0.0 else math.nan
            self.relative[i] = fast.theta[i] / level - 1.0 if level != 0.0 else math.nan
            if abs(self.z[i]) > bound:
                changing = True
        self.changing = changing

    def standard_error(self, index: int) -> float:
        """The fast estimate's standard error of parameter ``index``, relative to the slow level."""
        fast = self.fast
        inflate = max(1.0, fast.residual_variance) if math.isfinite(fast.residual_variance) else 1.0
        level = self.level[index]
        return sqrt(max(fast.covariance[index][index], 0.0) * inflate) / abs(level) if level else math.nan
