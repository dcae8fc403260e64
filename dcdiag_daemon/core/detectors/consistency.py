"""The measuring system against itself: the angle must be the integral of the speed.

The channels' accuracies h_i enter eq. 19 through det C and the condition of
eq. 17; they are a claim about the measuring system, and this detector
checks the claim: the angle reading must advance as the speed readings
integrate (trapezoid rule, Phi(k) = T * sum'(omega) since the window began).

The measuring model.  Eq. 8 has y_i = x_i (1 + e_i) with e_i ~ N(0, (h_i/3)^2).
Two parts of it matter here, and they act differently:

* a reading's *noise*: the project's simulator draws e_i afresh for every
  reading, so an angle reading errs by h_phi/3 * |phi|, relative to the
  absolute angle.  That is what this detector assumes, because it is the
  model the profile's h_phi states and the one the simulator (and the state
  estimator, ``core.estimator``) use; it is the pessimistic reading for an
  incremental encoder, whose error over an increment does not grow with
  |phi|.  At |phi| = 2000 rad and h_phi = 0.5 % one reading errs by 3.3 rad,
  more than a 100-step window's advance at cruise moves away from a 5 %
  gain fault: a check on two single readings goes blind on an axis that
  keeps turning.
* a channel's *gain*: a serviceable channel's C_ii lies within 1 +- h_i
  (the worst cases of eq. 10-14), so the angle's advance and the integrated
  speed may differ by up to (h_phi + h_omega) of the advance, whatever the
  noise.  A gain fault is a relative mismatch of the two beyond that, and
  it shows at every |phi|.

So each window compares the *means* of its first and last third:

    D = mean(phi - Phi over the last third) - mean(phi - Phi over the first third)
    A = mean(Phi over the last third) - mean(Phi over the first third)     (the advance)
    z = max(|D| - (h_phi + h_omega) |A| - J, 0) / sigma

sigma^2 holds what the noise of eq. 8 gives D: the angle readings of the two
thirds ((h_phi/3)^2 * sum(phi^2) / B^2 for a third of B readings), the speed
readings integrated over the window ((T h_omega/3)^2 * sum(omega^2), each
reading weighted at most T), and the trapezoid rule's own error, a_max T^2 / 2
at each change of acceleration (a_max = kM I_max / J), counted as one per
RULE_STEPS steps.  J allows for what that bound leaves out: over a step in
which the speed reading jumps by more than the drive can change it
(a_max T) and the two readings' noise (6 sigma each), the rule errs by up to
T/2 of the excess (a drive stopped dead against a hard stop, a reading that
drops out, whose mismatch then grows step by step).  Averaging B readings divides the angle noise by sqrt(B),
and the advance grows with the window: windows of three lengths (``BLOCKS``:
about 0.1 s, 1 s and 10 s at T = 1 ms) run side by side, the short one for
abrupt faults near the origin, the long ones for a gain, an offset or a stuck
reading at |phi| of thousands of rad.  A step fails when z exceeds SIGMAS
in any window.

The long windows move a block at a time.  Their thirds are whole blocks of
STEP_BLOCK steps (the short window's third), so they are summed from the
blocks' totals: per step one addition to the open block, per block one
push of each long window and one judgement, held over the next block's
steps.  Their word is then up to STEP_BLOCK - 1 steps old: 3 % of the 1 s
window, 0.3 % of the 10 s one, far below what these windows need to see a
gain or an offset grow out of the noise (the advance of several thirds of
them), and a fault they alone see is raised at most 33 ms later; the abrupt
faults, whose 20 ms is the short window's, are judged every step.  A held
word is one test, not 33: the false-alarm bound below holds as it is.  The
state is 100 steps and 300 blocks of five sums, not 10,000 steps.

False alarms.  For a serviceable measuring system D - (its gain mismatch) A
is a sum of independent normal errors of standard deviation at most sigma,
so each window exceeds SIGMAS = 6 with probability below 2e-9 (two-sided
normal tail), with channel gains anywhere within their bands; three windows
judge each step, so a step fails with probability below 6e-9, and the
debouncer needs ``raise_count`` of them.  tests/test_detectors.py checks the
rate over many healthy windows, at the gain corners and on a long cruise.

Protections.  A jump of the angle faster than the drive can turn and than
its noise allows (a position that wraps at its integer range, a re-homed
encoder) restarts the windows.  A window in which the drive has hardly
moved (rms speed below omega_min) is not judged: a scaled or frozen reading
of nothing proves nothing.

Conditions (``core.decision``).  Each judgement names the direction and the
quarter of the nominal speed in which the angle moved over the short window:
a stuck reading fails only where the drive runs at another speed than the
one it froze at, and a pass at the frozen speed is no evidence.  A pass in
which the speed or the angle reading has not changed over the short window
is evidence of nothing (condition 0): a frozen reading agrees with a drive
that holds its speed, and only a live one can show that it is well.  Nor is
a pass in which no window would have failed for a mismatch of twice the
gain band ((h_phi + h_omega) |A| >= SIGMAS sigma in none) or that reaches
back to the last failure: a window that straddles a dwell has advanced too
little to show a gain fault, one at |phi| where the noise of eq. 8 outgrows
the advance shows nothing, and one that holds the steps before a fault began
as well as those after it dilutes the fault with them (the long window,
passing 3 s into a fault of 10 s, says nothing of the last 3 s).  Where a
window does show, after the last failure, that the mismatch is gone, the
longer windows forget the steps up to that failure (a long window keeps
only the blocks that begin after it): they would otherwise judge the fault
that ended again, and raise it after its clear.
"""

from __future__ import annotations

import math
from math import fsum, sqrt
from typing import Final

from ..decision import FaultKind, Judgement
from ..profile import DriveProfile
from ..sample import Sample, finite
from . import Detector

STEP_BLOCK: Final = 33  # steps in a block: a third of the short window, and what the long windows are summed from
BLOCKS: Final = (STEP_BLOCK, 10 * STEP_BLOCK, 100 * STEP_BLOCK)  # readings in a third of each window
STEP_SLOTS: Final = 3 * STEP_BLOCK + 1  # steps the step rings hold: the short window and the one being written
BLOCK_SLOTS: Final = 3 * BLOCKS[-1] // STEP_BLOCK + 1  # blocks the block rings hold: the longest window and one
SIGMAS: Final = 6.0  # a normal error exceeds 6 sigma with probability 2e-9
RULE_STEPS: Final = 100  # steps per change of acceleration the trapezoid rule's error is counted for
BANDS: Final = 4  # speed bands per direction in a judgement's condition, each a quarter of the nominal speed

INVALID: Final = Judgement(None, math.nan, "invalid")
FILLING: Final = Judgement(None, math.nan, "filling")
STANDSTILL: Final = Judgement(None, math.nan, "standstill")


class _Rings:
    """Per entry (a step, or a block's total of STEP_BLOCK steps), in slot m % size: the angle less the
    integrated speed (phi - Phi), Phi, phi^2, omega^2, and the trapezoid rule's allowance for a jump of
    the speed (rad)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.residuals: list[float] = [0.0] * size
        self.integrals: list[float] = [0.0] * size
        self.angle_squares: list[float] = [0.0] * size
        self.speed_squares: list[float] = [0.0] * size
        self.jumps: list[float] = [0.0] * size


def _ring_sum(ring: list[float], start: int, stop: int) -> float:
    """fsum of the entries start .. stop - 1 (from 0, at most the ring's size of them) of ``ring``, in slot k % size.

    Taken as one or two slices of the ring: fsum is exactly rounded, so the order of the entries does not
    matter, and slicing is C where a comprehension over k % size is a boxed int and a call per entry.
    """
    if stop <= start:
        return 0.0
    size = len(ring)
    s = start % size
    e = s + (stop - start)
    return fsum(ring[s:e]) if e <= size else fsum(ring[s:] + ring[:e - size])


class _Window:
    """The running sums of one window of three thirds of ``block`` entries each over ``rings``.

    An entry is a step (the short window) or a block of ``entry`` steps (the
    long ones: their rings hold the blocks' totals).  Once full, the window
    holds entries m - 3B + 1 .. m; its first third m - 3B + 1 .. m - 2B, its
    last third m - B + 1 .. m.  It holds no entry before its ``origin`` (a
    reset's, or a restart's).  ``judge`` leaves the window's word in ``z``
    (-1 where it does not judge: not full, or at rest), ``shows`` and
    ``end`` (its newest step).
    """

    def __init__(self, block: int, entry: int, rings: _Rings, var_angle: float, var_speed: float,
                 var_rule: float, resting: float):
        self.block = block
        self.entries = 3 * block
        self.entry = entry
        steps = block * entry  # steps in a third
        self.steps = steps
        self.span = 3 * steps  # steps in the window
        self.rings = rings
        self._var_angle = var_angle / (steps * steps)
        self._var_speed = var_speed
        self._var_rule = var_rule * max(1.0, self.span / RULE_STEPS) ** 2
        self._resting = self.span * resting
        self.origin = 0
        self.z = -1.0
        self.shows = False
        self.end = -1
        self.reset()

    def reset(self) -> None:
        self.origin = 0
        self.first_residual = self.first_integral = self.first_square = 0.0
        self.last_residual = self.last_integral = self.last_square = 0.0
        self.speed_squares = self.jumps = 0.0
        self._since_resum = 0
        self.z = -1.0
        self.shows = False
        self.end = -1

    def full(self, m: int) -> bool:
        """Whether the window holds 3B entries at entry m."""
        return m - self.origin >= self.entries - 1

    def push(self, m: int) -> None:
        """Entry m (counted from the detector's reset) entered the rings."""
        b = self.block
        held = m - self.origin  # entries held before this one
        if held < 0:  # an entry that began before a restart's origin step
            return
        rings = self.rings
        size = rings.size
        residuals, integrals, angle_squares = rings.residuals, rings.integrals, rings.angle_squares
        s = m % size
        self.last_residual += residuals[s]
        self.last_integral += integrals[s]
        self.last_square += angle_squares[s]
        self.speed_squares += rings.speed_squares[s]
        self.jumps += rings.jumps[s]
        if held >= b:  # the last third's oldest moves to the middle
            s = (m - b) % size
            self.last_residual -= residuals[s]
            self.last_integral -= integrals[s]
            self.last_square -= angle_squares[s]
        if held >= 2 * b:  # the middle's oldest moves to the first third
            s = (m - 2 * b) % size
            self.first_residual += residuals[s]
            self.first_integral += integrals[s]
            self.first_square += angle_squares[s]
        if held >= self.entries:  # the first third's oldest leaves the window
            s = (m - self.entries) % size
            self.first_residual -= residuals[s]
            self.first_integral -= integrals[s]
            self.first_square -= angle_squares[s]
            self.speed_squares -= rings.speed_squares[s]
            self.jumps -= rings.jumps[s]
        self._since_resum += 1
        if self._since_resum >= self.entries:  # running sums drift: add them up afresh now and then
            self._resum(m)

    def judge(self, m: int, tolerance: float) -> None:
        """Judge the window at entry m: z, and whether a mismatch of twice the gain band would show."""
        self.end = (m + 1) * self.entry - 1
        if not (self.full(m) and self.moving()):
            self.z = -1.0
            self.shows = False
            return
        band = tolerance * abs(self.advance())
        sigma = self.sigma()
        self.z = max(abs(self.mismatch()) - band - self.jumps, 0.0) / sigma
        self.shows = band >= SIGMAS * sigma

    def restart(self, origin: int, n: int) -> None:
        """Hold only the steps from step ``origin`` on, at step n: the entries that begin at or after it."""
        entry = self.entry
        self.origin = (origin + entry - 1) // entry
        self._resum((n + 1) // entry - 1)
        self.z = -1.0
        self.shows = False

    def origin_step(self) -> int:
        """The first step the window may hold."""
        return self.origin * self.entry

    def _resum(self, m: int) -> None:
        b, o, rings = self.block, self.origin, self.rings
        last, end = max(m - b + 1, o), m + 1
        first, first_end = max(m - self.entries + 1, o), max(m - 2 * b + 1, o)
        self.last_residual = _ring_sum(rings.residuals, last, end)
        self.last_integral = _ring_sum(rings.integrals, last, end)
        self.last_square = _ring_sum(rings.angle_squares, last, end)
        self.first_residual = _ring_sum(rings.residuals, first, first_end)
        self.first_integral = _ring_sum(rings.integrals, first, first_end)
        self.first_square = _ring_sum(rings.angle_squares, first, first_end)
        self.speed_squares = _ring_sum(rings.speed_squares, first, end)
        self.jumps = _ring_sum(rings.jumps, first, end)
        self._since_resum = 0

    def moving(self) -> bool:
        """Whether the window's rms speed reading is at least omega_min."""
        return self.speed_squares >= self._resting

    def advance(self) -> float:
        """A: how far the integrated speed moved from the first third's mean to the last third's (rad)."""
        return (self.last_integral - self.first_integral) / self.steps

    def angle_advance(self) -> float:
        """How far the angle reading moved from the first third's mean to the last third's (rad)."""
        return (self.last_residual + self.last_integral - self.first_residual - self.first_integral) / self.steps

    def mismatch(self) -> float:
        """D: how far the angle less the integrated speed moved between the thirds' means (rad)."""
        return (self.last_residual - self.first_residual) / self.steps

    def sigma(self) -> float:
        """The standard deviation the noise of eq. 8 (and the trapezoid rule) gives D, at most."""
        return sqrt(self._var_angle * (self.first_square + self.last_square)
                    + self._var_speed * self.speed_squares + self._var_rule)


class ConsistencyDetector(Detector):
    """The short window's steps live in step rings of STEP_SLOTS slots, the long windows' blocks in block
    rings of BLOCK_SLOTS, overwritten in place.

    Step n since the last reset is in step slot n % STEP_SLOTS: its angle less
    the integrated speed (phi - Phi), Phi, phi^2 and omega^2; block j (steps
    STEP_BLOCK j .. STEP_BLOCK (j + 1) - 1) their totals, in block slot
    j % BLOCK_SLOTS once complete.  Each window keeps running sums over its
    thirds.  The short window is judged every step; the long ones as each
    block completes, their word held over the next block's steps.
    """

    kind = FaultKind.MEASURING_SYSTEM

    def __init__(self, profile: DriveProfile):
        self.step = profile.step
        h = profile.accuracy
        self._tolerance = h.position + h.speed
        a_max = profile.motor.kM * profile.limits.current / profile.motor.J
        self._steps = _Rings(STEP_SLOTS)
        self._blocks = _Rings(BLOCK_SLOTS)
        self._windows = [_Window(b // STEP_BLOCK if b > STEP_BLOCK else b, STEP_BLOCK if b > STEP_BLOCK else 1,
                                 self._blocks if b > STEP_BLOCK else self._steps,
                                 (h.position / 3.0) ** 2, (profile.step * h.speed / 3.0) ** 2,
                                 (a_max * profile.step**2 / 2.0) ** 2, profile.omega_min**2) for b in BLOCKS]
        self._short = self._windows[0]
        # a wrap or re-home: a step that turns further than the drive can over a short window,
        # beyond six sigma of the two angle readings' noise
        self._max_turn = 2.0 * profile.limits.speed * self._short.span * profile.step
        self._angle_noise = SIGMAS * h.position / 3.0
        self._band_width = profile.nominal_speed / BANDS
        # a step of the speed reading beyond what the drive can do (a_max T) and the two readings' noise
        self._max_change = a_max * profile.step
        self._speed_noise = SIGMAS * h.speed / 3.0
        self.reset()

    def reset(self) -> None:
        self._count = 0  # steps since the reset
        self._last_speed = self._last_angle = math.nan
        self._integral = 0.0
        self._same_speed = self._same_angle = 0  # steps in a row whose reading equals the one before
        self._last_failure = -1  # the step of the last failure since the reset
        self._in_block = 0  # steps of the open block so far
        # the open block's totals so far
        self._block_residual = self._block_integral = self._block_angle_square = 0.0
        self._block_speed_square = self._block_jump = 0.0
        for window in self._windows:
            window.reset()

    def threshold(self) -> float:
        """SIGMAS: a step fails when z is beyond it in any window."""
        return SIGMAS

    def judge(self, sample: Sample) -> Judgement:
        w, phi = sample.speed, sample.position
        if not (finite(w) and finite(phi)):
            self.reset()
            return INVALID
        if self._count and abs(phi - self._last_angle) > (self._max_turn
                                                          + self._angle_noise * (abs(phi) + abs(self._last_angle))):
            self.reset()
        if self._count:
            self._integral += 0.5 * self.step * (self._last_speed + w)
            self._same_speed = self._same_speed + 1 if w == self._last_speed else 0
            self._same_angle = self._same_angle + 1 if phi == self._last_angle else 0
        n = self._count
        self._count = n + 1
        integral = self._integral
        residual, angle_square, speed_square, jump = phi - integral, phi * phi, w * w, 0.0
        if n:
            excess = abs(w - self._last_speed) - self._max_change - self._speed_noise * (abs(w) + abs(self._last_speed))
            if excess > 0.0:  # the trapezoid rule errs by up to T/2 of a jump within the step
                jump = 0.5 * self.step * excess
        self._last_speed, self._last_angle = w, phi
        steps = self._steps
        s = n % STEP_SLOTS
        steps.residuals[s] = residual
        steps.integrals[s] = integral
        steps.angle_squares[s] = angle_square
        steps.speed_squares[s] = speed_square
        steps.jumps[s] = jump
        tolerance = self._tolerance
        short = self._short
        short.push(n)
        short.judge(n, tolerance)
        self._block_residual += residual
        self._block_integral += integral
        self._block_angle_square += angle_square
        self._block_speed_square += speed_square
        self._block_jump += jump
        self._in_block += 1
        windows = self._windows
        if self._in_block == STEP_BLOCK:  # a block completes: the long windows move on by it
            j = n // STEP_BLOCK
            blocks = self._blocks
            s = j % BLOCK_SLOTS
            blocks.residuals[s] = self._block_residual
            blocks.integrals[s] = self._block_integral
            blocks.angle_squares[s] = self._block_angle_square
            blocks.speed_squares[s] = self._block_speed_square
            blocks.jumps[s] = self._block_jump
            self._block_residual = self._block_integral = self._block_angle_square = 0.0
            self._block_speed_square = self._block_jump = 0.0
            self._in_block = 0
            for window in windows[1:]:
                window.push(j)
                window.judge(j, tolerance)
        worst = -1.0
        evidence = -1  # the shortest window that shows, after the last failure, that none is there
        for i, window in enumerate(windows):
            worst = max(worst, window.z)
            if evidence < 0 and window.shows and window.end - window.span >= self._last_failure:
                evidence = i
        if n < short.span - 1:
            return FILLING
        if worst < 0.0:
            return STANDSTILL
        if worst > SIGMAS:
            self._last_failure = n
            return Judgement(False, worst, "", self._condition())
        if evidence < 0 or max(self._same_speed, self._same_angle) >= short.span - 1:
            return Judgement(True, worst, "", 0)
        for window in windows[evidence + 1:]:
            if window.origin_step() <= self._last_failure:
                window.restart(self._last_failure + 1, n)
        return Judgement(True, worst, "", self._condition())

    def _condition(self) -> int:
        """The direction and quarter of the nominal speed in which the angle moved over the short window, as a bit."""
        short = self._short
        rate = short.angle_advance() / (2 * short.block * self.step)  # the thirds' centres are 2B steps apart
        band = min(int(abs(rate) / self._band_width), BANDS - 1)
        return 1 << (band + (BANDS if rate < 0.0 else 0))
