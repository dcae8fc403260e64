"""Judging whole simulated runs at once, exactly as the live daemon judges them step by step.

The live path judges one step at a time (``Criterion.evaluate`` and the
``Debouncer`` of ``core.decision``); calibration judges thousands of runs of
thousands of steps, so it does the same on arrays: the eq. 19 verdicts of
``core.criterion_arrays.evaluate_array``, the plan's condition of each step
(``plan_conditions``, as ``PlanConditions`` gives it), the m-of-n raise and
n-informative-in-a-row clear over the judged steps (``debounce``), and the
search for c_run, the least gamma at which a run raises
(``window_threshold``).  ``tests/test_calibration.py`` checks these against
the step-by-step objects.
"""

from __future__ import annotations

import math

import numpy as np

from .criterion import Criterion, Verdict
from .criterion_arrays import evaluate_array, previous_plan
from .decision import ANY_CONDITION, PlanConditions
from .profile import DecisionSettings


def judge(criterion: Criterion, speed: np.ndarray, planned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(judged mask, eq. 19 values) of consecutive steps of one or many runs.

    ``speed`` (..., steps) is omega^(k), ``planned`` (steps,) omega*(k+1).
    The previous step's plan omega*(k) enters STARTING as the live detector
    passes it; the first step has none (``previous_plan``).
    """
    planned = np.asarray(planned, dtype=float)
    verdicts, values = evaluate_array(criterion, speed, planned, previous_plan(planned))
    return verdicts <= Verdict.STALLED, values


def plan_conditions(conditions: PlanConditions, planned: np.ndarray) -> np.ndarray:
    """The condition (its bit) of each step of a run planned ``planned`` (steps,): ``PlanConditions.of``
    with the previous step's plan, the first step's its own (as the live detector has it)."""
    planned = np.asarray(planned, dtype=float)
    change = np.abs(planned) - np.abs(previous_plan(planned))
    motion = np.where(change >= conditions.steady_change, 1, np.where(change <= -conditions.steady_change, 2, 0))
    band = (np.abs(planned) >= conditions.high_speed).astype(np.int64)
    return np.left_shift(1, 2 * motion + band).astype(np.int64)


def window_counts(below: np.ndarray, window: int) -> np.ndarray:
    """Element j: how many of below[max(0, j - window + 1) : j + 1] are True."""
    c = np.concatenate((np.zeros(window, dtype=np.int64), np.cumsum(below, dtype=np.int64)))
    return c[window:] - c[:-window]


def window_threshold(values: np.ndarray, window: int, raise_count: int, first: int = 0) -> float:
    """c: the least gamma at which m-of-n debounce raises over these judged values.

    ``values`` are the eq. 19 values of consecutive judged steps (-inf for
    STALLED).  c is the least, over the windows ending at positions j >=
    ``first``, of the ``raise_count``-th smallest value of
    values[max(0, j - window + 1) : j + 1]; +inf where no window holds
    ``raise_count`` values.  A step fails where value <= gamma, so a window
    holds ``raise_count`` failures iff gamma >= its m-th smallest value.

    Found by bisection over the sorted values, each probe a sliding count.
    """
    v = np.asarray(values, dtype=float)
    m = raise_count
    if v.size < m or first >= v.size:
        return math.inf
    lo = max(first - window + 1, 0)
    candidates = np.unique(v[lo:])  # the answer is one of the values a qualifying window holds
    tail = v[lo:]
    offset = first - lo

    def raises(gamma: float) -> bool:
        return bool((window_counts(tail <= gamma, window)[offset:] >= m).any())

    if not raises(candidates[-1]):
        return math.inf
    high = candidates.size - 1  # raises(candidates[high]) holds, raises(candidates[low]) does not
    if raises(candidates[0]):
        return float(candidates[0])
    low = 0
    while high - low > 1:
        mid = (low + high) // 2
        if raises(candidates[mid]):
            high = mid
        else:
            low = mid
    return float(candidates[high])


def debounce(failed: np.ndarray, settings: DecisionSettings,
             conditions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(raise positions, clear positions) of the ``Debouncer`` over consecutive judged steps.

    Raise at the first position where at least raise_count of the last
    window judged steps failed, counting only steps after the last clear
    (a clear forgives the window's failures), the fault inactive.  A failure
    while active where the window again holds raise_count failures confirms
    the fault.  Clear at the first position that ends clear_count
    informative passes counted after the raise and after the last
    confirming failure.  A pass is informative where its condition shares a
    bit with those of the raise window's failures and of the confirming
    failures before it (``conditions``, one int per step; None: every step
    ``ANY_CONDITION``).  Exactly ``Debouncer.update`` without resets.
    """
    failed = np.asarray(failed, dtype=bool)
    n = failed.size
    condition = np.full(n, ANY_CONDITION, dtype=np.int64) if conditions is None else np.asarray(conditions,
                                                                                               dtype=np.int64)
    raises, clears = [], []
    position = 0
    while position < n:
        # the window's counts from this position on: a count of 0 for the steps before it
        counts = window_counts(failed[position:], settings.window)
        hits = np.flatnonzero(counts >= settings.raise_count)
        if hits.size == 0:
            break
        raised = position + int(hits[0])
        raises.append(raised)
        first = max(position, raised - settings.window + 1)
        at_raise = np.bitwise_or.reduce(np.where(failed[first:raised + 1], condition[first:raised + 1], 0))
        active = slice(raised, n)
        confirming = failed[active] & (counts[raised - position:] >= settings.raise_count)
        shown = np.where(confirming, condition[active], 0)
        shown[0] = at_raise
        known = np.bitwise_or.accumulate(shown)  # the conditions known at each step from the raise on
        cond = condition[active]
        informative = ~failed[active] & np.where(known != 0, (cond & known) != 0, cond != 0)
        counted = np.cumsum(informative)
        last_confirmed = np.maximum.accumulate(np.where(confirming, np.arange(n - raised), 0))
        hits = np.flatnonzero(counted - counted[last_confirmed] >= settings.clear_count)
        if hits.size == 0:
            break
        cleared = raised + int(hits[0])
        clears.append(cleared)
        position = cleared + 1
    return np.array(raises, dtype=np.int64), np.array(clears, dtype=np.int64)


def raise_times(criterion: Criterion, settings: DecisionSettings, time: np.ndarray, speed: np.ndarray,
                planned: np.ndarray, conditions: PlanConditions) -> tuple[np.ndarray, np.ndarray]:
    """(raise times, clear times) of the eq. 19 detector over one run's steps, as the daemon has them."""
    judged, values = judge(criterion, speed, planned)
    t = np.asarray(time)[judged]
    raised, cleared = debounce(values[judged] <= criterion.gamma, settings,
                               plan_conditions(conditions, planned)[judged])
    return t[raised], t[cleared]
