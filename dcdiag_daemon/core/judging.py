"""Judging whole simulated runs at once, exactly as the live daemon judges them step by step.

The live path judges one step at a time (``Criterion.evaluate`` and the
``Debouncer`` of ``core.decision``); calibration judges thousands of runs of
thousands of steps, so it does the same on arrays: the eq. 19 verdicts of
``core.criterion_arrays.evaluate_array``, the plan's condition of each step
(``plan_conditions``, as ``PlanConditions`` gives it), the raises and clears
over the judged steps (``debounce``: the ``Debouncer`` itself from the
first raise on, the steps before it on arrays), and the search for c_run,
the least gamma at which a run raises (``window_threshold``).  ``tests/test_calibration.py`` checks these against
the step-by-step objects.
"""

from __future__ import annotations

import math

import numpy as np

from .criterion import Criterion, Verdict
from .criterion_arrays import evaluate_array, previous_plan
from .decision import ANY_CONDITION, MOTIONS, Debouncer, Judgement, PlanConditions, Transition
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
    # the edges |omega*| is not at or above: the band's number (nan: all of them, at rest, as the live loop has it)
    band = (~(np.abs(planned)[:, None] >= np.asarray(conditions.edges)[None, :])).sum(axis=1)
    direction = (planned < 0.0).astype(np.int64)
    return np.left_shift(1, (direction * MOTIONS + motion) * conditions.bands + band).astype(np.int64)


def judgement_conditions(plan: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The condition of each judged step's eq. 19 judgement, as the live detector gives it: the plan's
    (``plan`` from ``plan_conditions``), every condition (ANY_CONDITION) where the drive stalled (-inf)."""
    return np.where(np.isneginf(values), ANY_CONDITION, plan)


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

    ``conditions`` holds each step's condition (None: every step
    ``ANY_CONDITION``).  Up to the first raise nothing but the window's
    count of failures matters, found on arrays; from the window before it
    on, the steps go through a ``Debouncer``: the clear rule (the share of
    each condition's steps that failed while the fault was held) is its,
    not a copy of it.
    """
    failed = np.asarray(failed, dtype=bool)
    n = failed.size
    hits = np.flatnonzero(window_counts(failed, settings.window) >= settings.raise_count)
    raises: list[int] = []
    clears: list[int] = []
    if hits.size:
        condition = [ANY_CONDITION] * n if conditions is None else np.asarray(conditions, dtype=np.int64).tolist()
        passed = (~failed).tolist()
        debouncer = Debouncer(settings)
        for i in range(max(int(hits[0]) - settings.window + 1, 0), n):  # the ring as it is at the first raise
            transition = debouncer.update(Judgement(passed[i], 0.0, "", condition[i]))
            if transition is Transition.RAISE:
                raises.append(i)
            elif transition is Transition.CLEAR:
                clears.append(i)
    return np.array(raises, dtype=np.int64), np.array(clears, dtype=np.int64)


def raise_times(criterion: Criterion, settings: DecisionSettings, time: np.ndarray, speed: np.ndarray,
                planned: np.ndarray, conditions: PlanConditions) -> tuple[np.ndarray, np.ndarray]:
    """(raise times, clear times) of the eq. 19 detector over one run's steps, as the daemon has them."""
    judged, values = judge(criterion, speed, planned)
    t = np.asarray(time)[judged]
    raised, cleared = debounce(values[judged] <= criterion.gamma, settings,
                               judgement_conditions(plan_conditions(conditions, planned)[judged], values[judged]))
    return t[raised], t[cleared]
