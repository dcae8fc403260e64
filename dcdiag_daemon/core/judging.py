"""Judging whole simulated runs at once, exactly as the live daemon judges them step by step.

The live path judges one step at a time (``Criterion.evaluate`` and the
``Debouncer`` of ``core.decision``); calibration judges thousands of runs of
thousands of steps, so it does the same on arrays: the eq. 19 verdicts of
``core.criterion_arrays.evaluate_array``, the m-of-n raise and n-in-a-row clear over the
judged steps (``debounce``), and the search for c_run, the least gamma at
which a run raises (``window_threshold``).  ``tests/test_calibration.py``
checks these against the step-by-step objects.
"""

from __future__ import annotations

import math

import numpy as np

from .criterion import Criterion, Verdict
from .criterion_arrays import evaluate_array, previous_plan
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


def debounce(failed: np.ndarray, settings: DecisionSettings) -> tuple[np.ndarray, np.ndarray]:
    """(raise positions, clear positions) of the ``Debouncer`` over consecutive judged steps.

    Raise at the first position where at least raise_count of the last
    window judged steps failed, counting only steps after the last clear
    (a clear forgives the window's failures), the fault inactive; clear at
    the first position, later than the raise, that ends clear_count passes
    in a row counted after the raise.  Exactly ``Debouncer.update`` without
    resets.
    """
    failed = np.asarray(failed, dtype=bool)
    n = failed.size
    index = np.arange(n)
    last_failure = np.maximum.accumulate(np.where(failed, index, -1)) if n else index
    passes_in_a_row = index - last_failure
    raises, clears = [], []
    position = 0
    while position < n:
        # the window's counts from this position on: a count of 0 for the steps before it
        hits = np.flatnonzero(window_counts(failed[position:], settings.window) >= settings.raise_count)
        if hits.size == 0:
            break
        raised = position + int(hits[0])
        raises.append(raised)
        after = raised + 1
        ok = (passes_in_a_row[after:] >= settings.clear_count) & (index[after:] - raised >= settings.clear_count)
        hits = np.flatnonzero(ok)
        if hits.size == 0:
            break
        cleared = after + int(hits[0])
        clears.append(cleared)
        position = cleared + 1
    return np.array(raises, dtype=np.int64), np.array(clears, dtype=np.int64)


def raise_times(criterion: Criterion, settings: DecisionSettings, time: np.ndarray, speed: np.ndarray,
                planned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(raise times, clear times) of the eq. 19 detector over one run's steps, as the daemon has them."""
    judged, values = judge(criterion, speed, planned)
    t = np.asarray(time)[judged]
    raised, cleared = debounce(values[judged] <= criterion.gamma, settings)
    return t[raised], t[cleared]

