"""The state-space model of eq. 2-5 and 20-23, against hand computation."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcdiag_daemon.core.model import det_state_matrix, load_torque_from_plan
from dcdiag_daemon.core.model_arrays import (
    continuous_matrices,
    det_state_matrix_array,
    det_state_matrix_squared,
    discrete_input_matrix,
    discrete_state_matrix,
)
from dcdiag_daemon.core.profile import MotorParameters

from .conftest import ISERMANN, PAPER

T = 1e-3


def test_continuous_matrices_of_eq_20_21():
    # Isermann's motor at 100 rad/s with M_H = 0.5 N*m:
    #   -R/L = -1.52/6.82e-3 = -222.8739,  -kE/L = -0.33/6.82e-3 = -48.3871
    #   kM/J = 0.33/1.92e-3 = 171.875
    #   -(kfr*w + M_H)/(J*w) = -(0.036 + 0.5)/(0.192) = -2.791667
    a, b, c = continuous_matrices(ISERMANN, 100.0, 0.5)
    expected = [[-222.8739, -48.3871, 0.0], [171.875, -2.791667, 0.0], [0.0, 1.0, 0.0]]
    np.testing.assert_allclose(a, expected, rtol=1e-6)
    np.testing.assert_allclose(b, [[146.6276], [0.0], [0.0]], rtol=1e-6)  # 1/L
    np.testing.assert_array_equal(c, np.eye(3))


def test_continuous_matrix_times_state_gives_eq_3():
    # Row 2 of A x must be (kM I - kfr w - M)/J whatever the speed.
    i, w, m = 3.0, 57.0, 0.8
    a, _, _ = continuous_matrices(ISERMANN, w, m)
    dw = (a @ [i, w, 0.0])[1]
    assert dw == pytest.approx((ISERMANN.kM * i - ISERMANN.kfr * w - m) / ISERMANN.J)


def test_load_torque_of_eq_23():
    # (110 - 100) * 1.92e-3 / 1e-3 = 19.2 N*m
    assert load_torque_from_plan(ISERMANN, T, 100.0, 110.0) == pytest.approx(19.2)


def test_discrete_state_matrix_worked_example():
    # Isermann's motor, T = 1 ms, w^(k) = 100 rad/s, w*(k+1) = 110 rad/s, by hand:
    #   1 - T R/L   = 1 - 0.2228739          = 0.7771261
    #   -T kE/L     = -0.0483871
    #   T kM/J      = 0.171875
    #   M_H         = 19.2 N*m (eq. 23)
    #   A22 = 1 - T (kfr w + M_H)/(J w) = 1 - 1e-3 * 19.236 / 0.192 = 0.8998125
    #   det = 0.7771261 * 0.8998125 + 0.0483871 * 0.171875
    #       = 0.6992678 + 0.0083165 = 0.7075843
    a = discrete_state_matrix(ISERMANN, T, 100.0, 110.0)
    expected = [[0.7771261, -0.0483871, 0.0], [0.171875, 0.8998125, 0.0], [0.0, 1e-3, 1.0]]
    np.testing.assert_allclose(a, expected, rtol=1e-6, atol=1e-12)
    assert det_state_matrix(ISERMANN, T, 100.0, 110.0) == pytest.approx(0.7075843, rel=1e-6)
    assert det_state_matrix_squared(0.7075843) == pytest.approx(0.5006755, rel=1e-6)


def test_discrete_input_matrix_is_t_times_b():
    np.testing.assert_allclose(discrete_input_matrix(ISERMANN, T), [[T / 6.82e-3], [0.0], [0.0]])


def test_paper_figure_1_crossing_at_twice_nominal():
    # det = 0 where w*/w = 2 - T kfr/J + T^2 kE kM / (L J (1 - T R/L)):
    #   T = 1 ms:   2 - 0.0002 + 0.36e-6 / (5e-5 * 0.76)   = 2.009274 -> 321.48 rad/s
    #   T = 0.1 ms: 2 - 0.00002 + 0.36e-8 / (5e-7 * 0.976) = 2.000054 -> 320.01 rad/s
    assert det_state_matrix(PAPER, 1e-3, 160.0, 321.48) == pytest.approx(0.0, abs=1e-4)
    assert det_state_matrix(PAPER, 1e-4, 160.0, 320.01) == pytest.approx(0.0, abs=1e-5)
    assert det_state_matrix(PAPER, 1e-3, 160.0, 300.0) > 0 > det_state_matrix(PAPER, 1e-3, 160.0, 330.0)


def test_singular_speed_is_an_error_not_a_number():
    with pytest.raises(ValueError, match="omega"):
        discrete_state_matrix(ISERMANN, T, 0.0, 10.0)
    with pytest.raises(ValueError, match="omega"):
        continuous_matrices(ISERMANN, 0.0, 0.0)


motors = st.builds(
    MotorParameters,
    R=st.floats(0.05, 5.0),
    L=st.floats(1e-3, 0.05),
    kE=st.floats(0.01, 2.0),
    kM=st.floats(0.01, 2.0),
    J=st.floats(1e-5, 0.1),
    kfr=st.floats(0.0, 0.05),
)
speeds = st.floats(0.5, 400.0) | st.floats(-400.0, -0.5)


@given(motors, speeds, st.floats(-400.0, 400.0), st.floats(1e-5, 1e-3))
def test_closed_form_det_equals_numpy_det(motor, w, w_star, step):
    expected = np.linalg.det(discrete_state_matrix(motor, step, w, w_star))
    got = det_state_matrix(motor, step, w, w_star)
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-9 * (1 + abs(w_star / w)))


@given(motors, st.lists(st.tuples(speeds, st.floats(-400.0, 400.0)), min_size=1, max_size=30))
def test_vectorised_det_equals_scalar(motor, pairs):
    w, w_star = np.array(pairs).T
    got = det_state_matrix_array(motor, T, w, w_star)
    expected = [det_state_matrix(motor, T, a, b) for a, b in pairs]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
