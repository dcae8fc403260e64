"""Eq. 7 and eq. 19, with the rules for the steps where eq. 22 breaks."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcdiag_daemon.core.criterion import Criterion, Verdict
from dcdiag_daemon.core.criterion_arrays import (
    evaluate_array,
    observability_matrix,
    observability_rank,
    previous_plan,
    rank_criterion,
    window_minimum,
)
from dcdiag_daemon.core.model_arrays import discrete_state_matrix

from .conftest import ISERMANN, make_profile

OMEGA_MIN = 8.0


@pytest.fixture
def criterion():
    return Criterion.from_profile(make_profile(h=(0.01, 0.01, 0.01), omega_min=OMEGA_MIN, gamma=0.05))


def test_eq19_at_cruise_matches_method_md(criterion):
    # method.md: Isermann's motor at cruise, T = 1 ms, h = 1 % on each channel:
    #   det A~ = 0.7771261 * (1 - 1.875e-4) + 1e-6 * 0.1089 / (6.82e-3 * 1.92e-3)
    #          = 0.7769804 + 0.0083162 = 0.7852966
    #   0.7852966^3 * 0.99^3 = 0.484282 * 0.970299 = 0.469899  ("0.47")
    verdict, value = criterion.evaluate(150.0, 150.0)
    assert verdict is Verdict.EVALUATED
    assert value == pytest.approx(0.469899, rel=1e-5)
    assert value > criterion.gamma  # the step passes


def test_worked_example_value(criterion):
    # det A~ = 0.7075843 (test_model); 0.7075843^3 * 0.970299 = 0.3542702 * 0.970299 = 0.3437480
    assert criterion.evaluate(100.0, 110.0)[1] == pytest.approx(0.3437480, rel=1e-6)


def test_command_beyond_twice_the_speed_is_unidentifiable(criterion):
    verdict, value = criterion.evaluate(100.0, 250.0)
    assert verdict is Verdict.EVALUATED and value < 0
    assert value <= criterion.gamma


def test_standstill_is_not_evaluated(criterion):
    for w, w_star in [(0.0, 0.0), (7.9, -7.9), (-3.0, 2.0)]:
        verdict, value = criterion.evaluate(w, w_star)
        assert verdict is Verdict.STANDSTILL and not verdict.judged
        assert math.isnan(value)


def test_commanded_but_not_moving_is_judged_unidentifiable(criterion):
    for w, w_star in [(0.0, 100.0), (7.9, 8.0), (-0.5, -50.0)]:
        verdict, value = criterion.evaluate(w, w_star)
        assert verdict is Verdict.STALLED and verdict.judged
        assert value == -math.inf
        assert value <= criterion.gamma


def test_the_first_step_of_a_start_is_not_a_stall(criterion):
    # told to leave rest just now: w*(k) = 0 < omega_min <= w*(k+1) = 9
    verdict, value = criterion.evaluate(0.5, 9.0, 0.0)
    assert verdict is Verdict.STARTING and not verdict.judged and math.isnan(value)
    # still not moving one step later: a stall
    assert criterion.evaluate(0.5, 10.0, 9.0)[0] is Verdict.STALLED


def test_reversal_is_not_evaluated(criterion):
    verdict, value = criterion.evaluate(50.0, -50.0)
    assert verdict is Verdict.REVERSAL and not verdict.judged and math.isnan(value)


def test_deceleration_to_rest_is_evaluated(criterion):
    # w* = 0: A22 = 2 - 1.875e-4; det = 0.7771261 * 1.9998125 + 0.0083165 = 1.5624230, healthy
    verdict, value = criterion.evaluate(20.0, 0.0)
    assert verdict is Verdict.EVALUATED
    assert value == pytest.approx(1.5624230**3 * 0.970299, rel=1e-5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_are_invalid(criterion, bad):
    for w, w_star in [(bad, 100.0), (100.0, bad)]:
        verdict, value = criterion.evaluate(w, w_star)
        assert verdict is Verdict.INVALID and math.isnan(value)


finite = st.floats(-300.0, 300.0)
anything = finite | st.sampled_from([math.nan, math.inf, -math.inf, 0.0, OMEGA_MIN, -OMEGA_MIN])


@given(anything, anything, anything | st.none())
def test_verdict_rules(w, w_star, before):
    c = Criterion.from_profile(make_profile(omega_min=OMEGA_MIN))
    verdict = c.verdict(w, w_star, before)
    if not (math.isfinite(w) and math.isfinite(w_star)):
        assert verdict is Verdict.INVALID
    elif abs(w) < OMEGA_MIN and abs(w_star) < OMEGA_MIN:
        assert verdict is Verdict.STANDSTILL
    elif abs(w) < OMEGA_MIN and before is not None and not abs(before) >= OMEGA_MIN:
        assert verdict is Verdict.STARTING
    elif abs(w) < OMEGA_MIN:
        assert verdict is Verdict.STALLED
    elif abs(w_star) >= OMEGA_MIN and w * w_star < 0:
        assert verdict is Verdict.REVERSAL
    else:
        assert verdict is Verdict.EVALUATED


@given(st.lists(st.tuples(anything, anything), min_size=1, max_size=40))
def test_vectorised_evaluation_equals_scalar(pairs):
    c = Criterion.from_profile(make_profile(omega_min=OMEGA_MIN))
    w, w_star = np.array(pairs, dtype=float).T
    verdicts, values = evaluate_array(c, w, w_star, previous_plan(w_star))
    before = None
    for (a, b), v, x in zip(pairs, verdicts, values):
        verdict, value = c.evaluate(a, b, before)
        before = b
        assert v == verdict
        if math.isnan(value):
            assert math.isnan(x)
        else:
            assert x == pytest.approx(value, rel=1e-12)


def test_rank_of_eq7_full_with_every_channel():
    a = discrete_state_matrix(ISERMANN, 1e-3, 100.0, 110.0)
    assert observability_rank(a, np.eye(3)) == 3
    assert rank_criterion(a, np.diag([0.99, 1.01, 1.0]))


def test_rank_of_eq7_loses_the_angle_with_current_only():
    # With C = [1 0 0] every row c A~^j has a zero third entry (A~'s third
    # column is [0, 0, 1]^T and c's third entry is 0): the angle is unobservable.
    a = discrete_state_matrix(ISERMANN, 1e-3, 100.0, 110.0)
    c = np.array([[1.0, 0.0, 0.0]])
    assert observability_matrix(a, c).shape == (3, 3)
    assert observability_rank(a, c) == 2
    assert not rank_criterion(a, c)
    # the angle alone sees everything: phi -> omega (T) -> I (T kM/J)
    assert observability_rank(a, np.array([[0.0, 0.0, 1.0]])) == 3


def test_rank_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="3 columns"):
        observability_matrix(np.eye(3), np.eye(2))


def test_window_minimum_is_the_paper_min_over_steps():
    values = np.array([0.5, 0.4, 0.6, -1.0, 0.7, 0.8])
    np.testing.assert_array_equal(window_minimum(values, 3), [0.4, -1.0, -1.0, -1.0])
    assert window_minimum(values, 7).size == 0
