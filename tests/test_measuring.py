"""The measuring system of eq. 8-17."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcdiag_daemon.core.measuring import (
    det_c_lower,
    det_c_lower_first_order,
    det_c_upper,
    det_c_upper_first_order,
    measurement_matrix,
    measuring_system_identifiable,
)

H = (0.01, 0.02, 0.005)


def test_worst_case_determinants_by_hand():
    # 0.99 * 0.98 * 0.995 = 0.965349 ; 1.01 * 1.02 * 1.005 = 1.035351
    assert det_c_lower(H) == pytest.approx(0.965349, rel=1e-12)
    assert det_c_upper(H) == pytest.approx(1.035351, rel=1e-12)
    # eq. 11 and 13: 1 -/+ 0.035
    assert det_c_lower_first_order(H) == pytest.approx(0.965)
    assert det_c_upper_first_order(H) == pytest.approx(1.035)


def test_equal_channels_give_eq_12_and_14():
    assert det_c_lower_first_order((0.02,) * 3) == pytest.approx(1 - 3 * 0.02)
    assert det_c_upper_first_order((0.02,) * 3) == pytest.approx(1 + 3 * 0.02)


def test_measurement_matrix_is_diagonal_of_eq_8():
    np.testing.assert_allclose(measurement_matrix([0.01, -0.02, 0.0]), np.diag([1.01, 0.98, 1.0]))


def test_condition_of_eq_17():
    assert measuring_system_identifiable((0.3, 0.3, 0.39))
    assert not measuring_system_identifiable((0.3, 0.3, 0.4))
    assert not measuring_system_identifiable((0.5, 0.5, 0.1))


@given(st.lists(st.floats(0.0, 0.3), min_size=3, max_size=3), st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_any_error_within_accuracy_lies_between_the_worst_cases(h, fraction):
    errors = [hi * f for hi, f in zip(h, fraction)]
    det = np.linalg.det(measurement_matrix(errors))
    assert det_c_lower(h) - 1e-12 <= det <= det_c_upper(h) + 1e-12
    # the first-order forms bound the exact ones from outside on the low side
    assert det_c_lower_first_order(h) <= det_c_lower(h) + 1e-12
