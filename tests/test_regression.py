"""The regressor rows, recursive least squares and the batch fit: cases worked by hand, numpy as the reference."""

import math

import numpy as np
import pytest

from dcdiag_daemon.core.least_squares import fit, t_quantile
from dcdiag_daemon.core.regression import (
    RecursiveLeastSquares,
    ChannelNoise,
    Window,
    electrical_row,
    step_weights,
)


# --- rows --------------------------------------------------------------------------------------------------


def test_rows_by_hand():
    # a window of 2 ms: integral I = 3 A*ms, integral omega = 200 rad/s * ms, I from 1 A to 2 A
    phi = electrical_row(1.0, 2.0, 3e-3, 0.2, 2e-3)
    assert phi == pytest.approx((1.5, 500.0, 100.0))


def test_a_window_of_two_steps_by_hand():
    w = Window(length=2, step=1e-3)
    # readings (I, omega, U): U(k) is the mean voltage over [t_k, t_k+1)
    assert not w.push(1.0, 10.0, 5.0)
    assert not w.push(2.0, 20.0, 7.0)
    assert w.push(4.0, 40.0, 99.0)  # its voltage belongs to the step after the window
    # trapezoid: integral I = 1 ms * (1/2 + 2 + 4/2) = 4.5 mA*s; integral omega = 45 mrad; integral U = 12 mV*s
    assert w.electrical_regressors == pytest.approx((4.5e-3 / 2e-3, 3.0 / 2e-3, 45e-3 / 2e-3))
    assert w.electrical_value == pytest.approx(12e-3 / 2e-3)
    assert w.mechanical_regressors == pytest.approx((2.25, -22.5, -1.0))
    assert w.mechanical_value == pytest.approx(30.0 / 2e-3)
    # the next window starts at the next reading: none is shared
    assert not w.push(4.0, 40.0, 1.0)
    assert not w.push(4.0, 40.0, 1.0)
    assert w.push(4.0, 40.0, 1.0)
    assert w.mechanical_value == 0.0 and w.electrical_value == pytest.approx(1.0)


def test_modulated_step_weights_by_hand():
    # v_j proportional to u (1 - u) at u = (j + 1/2) / n, summing to n: n = 3 gives u = 1/6, 1/2, 5/6,
    # u (1 - u) = 5/36, 9/36, 5/36, so v = 3 * (5, 9, 5) / 19; plain weights are all 1
    assert step_weights(3, True) == pytest.approx([15 / 19, 27 / 19, 15 / 19])
    assert step_weights(3, False) == [1.0, 1.0, 1.0]
    assert sum(step_weights(50, True)) == pytest.approx(50.0)


def test_a_modulated_window_of_three_steps_by_hand():
    # v = (15, 27, 15) / 19 (above), span S = 3 ms.  Summed by parts the value is sum_k alpha_k omega_k with
    # alpha_k = (v_k-1 - v_k) / S: (-15, -12, 12, 15) / (19 S); the integrals weigh reading k by
    # beta_k = T (v_k-1 + v_k) / (2 S): (15, 42, 42, 15) / 114
    w = Window(length=3, step=1e-3, modulated=True)
    for i, omega in ((1.0, 0.0), (1.0, 3.0), (1.0, 6.0), (1.0, 9.0)):
        w.push(i, omega, 0.0)
    # a constant acceleration of 3000 rad/s^2: (-12*3 + 12*6 + 15*9) / (19 * 3 ms) = 171 / 57e-3 = 3000, as the
    # end-point difference gives it; the weighted mean speed (42*3 + 42*6 + 15*9) / 114 = 4.5
    assert w.mechanical_value == pytest.approx(3000.0)
    assert w.mechanical_regressors == pytest.approx((1.0, -4.5, -1.0))
    # a speed that jumps in the last step only: the steps weigh the jump by v_2 = 15/19, the end-point difference
    # by 1 (9 / 3 ms = 3000)
    w = Window(length=3, step=1e-3, modulated=True, speed_noise=ChannelNoise(0.0, 1.0))
    for omega in (0.0, 0.0, 0.0, 9.0):
        w.push(1.0, omega, 0.0)
    assert w.mechanical_value == pytest.approx(15 / 19 * 9.0 / 3e-3)
    # white speed noise of sigma 1: var = sum alpha_k^2 = (15^2 + 12^2 + 12^2 + 15^2) / (19 S)^2 = 738 / (361 S^2),
    # against 2 / S^2 for the end-point difference
    assert w.mechanical_variance((0.0, 0.0, 0.0)) == pytest.approx(738 / 361 / 3e-3**2)


def test_a_window_restarts_at_a_gap_and_at_nan():
    w = Window(length=2, step=1e-3)
    w.push(1.0, 10.0, 5.0)
    w.push(2.0, 20.0, 5.0)
    assert not w.push(4.0, 40.0, 5.0, continuous=False)  # a new window opens here
    w.push(4.0, 40.0, 5.0)
    assert w.push(4.0, 40.0, 5.0) and w.mechanical_value == 0.0
    w.push(1.0, 10.0, 5.0)
    assert not w.push(math.nan, 20.0, 5.0)
    assert not w.push(1.0, 10.0, 5.0)  # opens anew
    w.push(1.0, 10.0, 5.0)
    assert w.push(1.0, 10.0, 5.0)
    assert not w.push(1.0, 10.0, math.nan)
    w.push(1.0, 10.0, 5.0)
    assert w.push(1.0, 10.0, 5.0) and math.isnan(w.electrical_value)
    assert math.isfinite(w.mechanical_value)


def test_the_rows_of_a_linear_motion_satisfy_both_equations():
    # I and omega both linear in t: the trapezoid is exact.  J dw/dt = kM I - kfr w - M holds for all t
    # when dw/dt = a and kM dI/dt = kfr a; I(0) from the balance at t = 0.
    r, l, ke, km, j, kfr, m = 0.9, 6.5e-3, 0.3, 0.3, 1.5e-3, 3e-4, 0.1
    a, w0 = 50.0, 10.0
    slope = kfr * a / km
    i0 = (j * a + kfr * w0 + m) / km
    t = np.arange(41) * 1e-3
    current, speed = i0 + slope * t, w0 + a * t
    # U(k) is the mean over [t_k, t_k+1): for linear signals, the equation at the step's midpoint
    mid = t + 0.5e-3
    voltage = r * (i0 + slope * mid) + l * slope + ke * (w0 + a * mid)
    w = Window(length=10, step=1e-3)
    rows = []
    for k in range(41):
        if w.push(current[k], speed[k], voltage[k]):
            rows.append((w.electrical_regressors, w.electrical_value, w.mechanical_regressors, w.mechanical_value))
    assert len(rows) == 3  # readings 0-10, 11-21, 22-32; 33-40 is left open
    for e_phi, e_y, m_phi, m_y in rows:
        assert m_y == pytest.approx(a)
        assert np.dot(m_phi, [km / j, kfr / j, m / j]) == pytest.approx(m_y, rel=1e-9)
        assert np.dot(e_phi, [r, l, ke]) == pytest.approx(e_y, rel=1e-12)


@pytest.mark.parametrize("modulated", [False, True])
def test_row_variances_match_monte_carlo_of_the_channel_noise(modulated):
    # the variance formulas against the spread of the rows of noisy readings (eq. 8: sigma = h |x| / 3,
    # plus a floor)
    rng = np.random.default_rng(1)
    h_i, h_w, floor_i, floor_w = 0.03, 0.02, 0.01, 0.05
    current = np.full(11, 3.0)  # held: the trapezoid is exact for it (its own error term: the next test)
    speed = np.linspace(100.0, 0.0, 11)
    theta_e, theta_m = (0.9, 6.5e-3, 0.3), (200.0, 0.2, 50.0)
    e_res, m_res = [], []

    def window():
        return Window(length=10, step=1e-3, current_noise=ChannelNoise(h_i, floor_i),
                      speed_noise=ChannelNoise(h_w, floor_w), modulated=modulated)

    for _ in range(20000):
        w = window()
        i = current * (1 + h_i / 3 * rng.standard_normal(11)) + floor_i * rng.standard_normal(11)
        s = speed * (1 + h_w / 3 * rng.standard_normal(11)) + floor_w * rng.standard_normal(11)
        for k in range(11):
            w.push(i[k], s[k], 0.0)
        e_res.append(np.dot(w.electrical_regressors, theta_e))
        m_res.append(w.mechanical_value - np.dot(w.mechanical_regressors, theta_m))
    w = window()
    for k in range(11):
        w.push(current[k], speed[k], 0.0)
    assert np.var(e_res) == pytest.approx(w.electrical_variance(theta_e), rel=0.04)
    assert np.var(m_res) == pytest.approx(w.mechanical_variance(theta_m), rel=0.04)


def test_a_current_that_steps_within_a_window_counts_the_trapezoids_own_error():
    # noiseless readings: the only variance is the trapezoid's bound, |dI| T / 2 per step, taken as uniform:
    # (T dI / 2)^2 / 3 per step, in the mean current (/ span^2), times R^2 in the electrical row
    w = Window(length=2, step=1e-3)
    for i in (0.0, 6.0, 6.0):
        w.push(i, 0.0, 0.0)
    assert w.electrical_variance((0.9, 6.5e-3, 0.3)) == pytest.approx(0.9**2 * (1e-3 * 6.0 / 2) ** 2 / 3 / (2e-3) ** 2)
    assert w.mechanical_variance((200.0, 0.2, 0.0)) == pytest.approx(200.0**2 * (1e-3 * 6.0 / 2) ** 2 / 3 / (2e-3) ** 2)


# --- recursive least squares ---------------------------------------------------------------------------------


def test_an_rls_step_by_hand():
    rls = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0])
    # one row spans one direction only: the information matrix has rank 1, the estimate is held, the row kept aside
    assert not rls.update([1.0, 0.0], 2.0)
    assert rls.theta == [0.0, 0.0] and not rls.excited
    assert rls.held_information == [[1.0, 0.0], [0.0, 0.0]] and rls.held_vector == [2.0, 0.0]
    # the second row makes it rank 2: the held row joins first, P = (I + diag(1, 0))^-1 = diag(1/2, 1),
    # theta = P [2, 0] = [1, 0]; then this row: P phi = [1/2, 2], phi' P phi = 9/2, K = [1, 4] / 11,
    # e = 5 - 1 = 4: theta = [15/11, 16/11], P = P - K (P phi)' = [[5, -2], [-2, 3]] / 11.  That is the
    # batch solution of both rows and the prior: (I + sum phi phi')^-1 sum phi y = [[3, 2], [2, 5]]^-1 [7, 10]
    assert rls.update([1.0, 2.0], 5.0)
    assert rls.theta == pytest.approx([15 / 11, 16 / 11])
    assert np.array(rls.covariance) == pytest.approx(np.array([[5 / 11, -2 / 11], [-2 / 11, 3 / 11]]))
    assert rls.held_information == [[0.0, 0.0], [0.0, 0.0]] and rls.held_vector == [0.0, 0.0]


def test_a_row_not_counted_moves_theta_but_not_the_residual_variance():
    # one parameter, a prior of variance 1e6 at 0: row y = 1 sets theta ~ 1 (its residuals e_prior * e_post ~ 1e-6);
    # y = 3 with P ~ 1: gain 1/2, theta = 2, e_prior * e_post = 2 * 1; residual variance 2 / (2 rows - 1)
    def fit():
        rls = RecursiveLeastSquares([0.0], [1e6])
        rls.update([1.0], 1.0)
        rls.update([1.0], 3.0)
        return rls
    rls = fit()
    assert rls.residual_variance == pytest.approx(2.0, rel=1e-5)
    # y = 10, P ~ 1/2: gain 1/3, theta = 2 + 8/3 = 14/3 either way; counted, e_prior * e_post = 8 * 16/3 joins
    # the cost: (2 + 128/3) / 2 = 22.33; not counted, the residual variance stays 2
    counted, left_out = fit(), fit()
    counted.update([1.0], 10.0)
    left_out.update([1.0], 10.0, counted=False)
    assert counted.theta == pytest.approx([14 / 3], rel=1e-5) and left_out.theta == counted.theta
    assert counted.residual_variance == pytest.approx((2 + 128 / 3) / 2, rel=1e-5)
    assert left_out.residual_variance == pytest.approx(2.0, rel=1e-5)


def test_an_rls_step_with_forgetting_by_hand():
    rls = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0], forgetting=0.5)
    assert not rls.update([1.0, 0.0], 2.0)
    # the held row joins as above (theta = [1, 0], P = diag(1/2, 1)); this row: P phi = [1/2, 2],
    # denominator lambda + phi' P phi = 5: K = [1/10, 4/10], e = 4: theta = [1.4, 1.6];
    # P = (P - K (P phi)') / lambda = [[0.45, -0.2], [-0.2, 0.2]] / 0.5
    assert rls.update([1.0, 2.0], 5.0)
    assert rls.theta == pytest.approx([1.4, 1.6])
    assert np.array(rls.covariance) == pytest.approx(np.array([[0.9, -0.4], [-0.4, 0.4]]))


def test_held_rows_are_forgotten_as_the_information_is_and_join_at_the_next_excited_row():
    rls = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0], forgetting=0.5)
    assert not rls.update([1.0, 0.0], 2.0)
    assert not rls.update([1.0, 0.0], 4.0)
    # held: H = 0.5 * [[1, 0], [0, 0]] + [[1, 0], [0, 0]] = diag(1.5, 0), h = 0.5 * [2, 0] + [4, 0] = [5, 0]
    assert rls.held_information == [[1.5, 0.0], [0.0, 0.0]] and rls.held_vector == [5.0, 0.0]
    # P was not forgotten while held (no wind-up): still I
    assert rls.covariance == [[1.0, 0.0], [0.0, 1.0]]
    assert rls.update([0.0, 1.0], 3.0)
    # joined: P = diag(1 / 2.5, 1), theta = [5 / 2.5, 0] = [2, 0]; this row: P phi = [0, 1], denominator
    # 0.5 + 1: K = [0, 2/3], e = 3: theta = [2, 2]; P = diag(0.4, 1 - 2/3) / 0.5
    assert rls.theta == pytest.approx([2.0, 2.0])
    assert np.array(rls.covariance) == pytest.approx(np.array([[0.8, 0.0], [0.0, 2 / 3]]))


def test_a_weighted_rls_step_is_the_step_of_a_row_scaled_by_root_weight():
    a = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0])
    b = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0])
    for phi, y in (([1.0, 0.0], 2.0), ([1.0, 2.0], 5.0), ([3.0, -1.0], 1.0)):
        a.update(phi, y, weight=4.0)
        b.update([2.0 * v for v in phi], 2.0 * y)
    assert a.theta == pytest.approx(b.theta)
    assert np.array(a.covariance) == pytest.approx(np.array(b.covariance))


def test_rls_without_forgetting_reaches_the_batch_solution_of_numpy():
    rng = np.random.default_rng(3)
    phi = rng.normal(size=(200, 3)) * [1.0, 100.0, 0.01]
    y = phi @ [2.0, -0.5, 30.0] + rng.normal(scale=0.1, size=200)
    rls = RecursiveLeastSquares([0.0, 0.0, 0.0], [1e9, 1e9, 1e9])
    for row, value in zip(phi, y):
        rls.update(row.tolist(), float(value))
    # the rows before the rank reached 3 were held and joined at the first update: numpy on every row
    first = 200 - rls.updates
    assert first >= 2
    reference, *_ = np.linalg.lstsq(phi, y, rcond=None)
    assert rls.theta == pytest.approx(reference, rel=1e-6)
    residual = y - phi @ reference
    assert rls.residual_variance == pytest.approx(residual @ residual / (rls.updates - 3), rel=1e-4)
    unscaled = np.linalg.inv(phi.T @ phi)
    assert np.array(rls.covariance) == pytest.approx(unscaled, rel=1e-4)


def test_rls_holds_at_one_constant_speed_and_says_not_excited():
    # cruise: I, omega and the constant column are proportional, kM/J, kfr/J and M/J cannot be told apart
    rls = RecursiveLeastSquares([200.0, 0.2, 0.0], [1e4, 1.0, 1e4], forgetting=0.99)
    rng = np.random.default_rng(0)
    for _ in range(500):
        assert not rls.update([0.5, -150.0, -1.0], float(rng.normal(scale=50.0)))
    assert rls.theta == [200.0, 0.2, 0.0] and not rls.excited and rls.updates == 0
    assert np.diag(rls.covariance) == pytest.approx([1e4, 1.0, 1e4])  # no wind-up


def test_rls_tracks_a_parameter_step_with_forgetting():
    rng = np.random.default_rng(2)
    rls = RecursiveLeastSquares([0.0, 0.0], [1e6, 1e6], forgetting=0.95)
    for k in range(600):
        true = [1.0, 2.0] if k < 300 else [1.5, 2.0]
        phi = [float(rng.normal()), 1.0]
        rls.update(phi, float(np.dot(phi, true) + rng.normal(scale=0.01)))
    assert rls.theta == pytest.approx([1.5, 2.0], abs=0.02)


def test_rls_ignores_rows_that_are_not_finite():
    rls = RecursiveLeastSquares([1.0], [1.0])
    assert not rls.update([math.nan], 1.0)
    assert not rls.update([1.0], math.inf)
    assert not rls.update([1.0], 1.0, weight=0.0)
    assert rls.information == [[0.0]]


def test_rls_refuses_a_bad_setup():
    with pytest.raises(ValueError, match="one initial variance per parameter"):
        RecursiveLeastSquares([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="forgetting"):
        RecursiveLeastSquares([1.0], [1.0], forgetting=1.5)
    with pytest.raises(ValueError, match="positive"):
        RecursiveLeastSquares([1.0], [0.0])


# --- batch least squares -------------------------------------------------------------------------------------


def test_a_three_row_fit_by_hand():
    # y = a + b x through (0, 1), (1, 3), (2, 4): x mean 1, Sxx = 2, Sxy = 3 -> b = 3/2, a = 8/3 - 3/2 = 7/6;
    # residuals -1/6, 1/3, -1/6: RSS = 1/6, s^2 = RSS / (3 - 2) = 1/6;
    # var b = s^2 / Sxx = 1/12, var a = s^2 (1/3 + 1/2) = 5/36, cov = -s^2 / Sxx = -1/12
    result = fit([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]], [1.0, 3.0, 4.0])
    assert result.theta == pytest.approx([7 / 6, 3 / 2])
    assert result.covariance == pytest.approx(np.array([[5 / 36, -1 / 12], [-1 / 12, 1 / 12]]))
    assert result.residuals == pytest.approx([-1 / 6, 1 / 3, -1 / 6])
    assert result.residual_rms == pytest.approx(math.sqrt(1 / 18))
    assert math.isnan(result.normalised_rms)
    # 95 % with 1 degree of freedom: t = 12.706 (the tables)
    assert result.half_widths() == pytest.approx(12.706 * np.sqrt([5 / 36, 1 / 12]), rel=1e-4)


def test_weights_are_inverse_variances():
    # each row counts as the row divided by its standard deviation (0.1, and 0.2 for the last); the rows
    # fit worse than their variances allow (s > 1), so both covariances scale by the same s^2
    phi = [[1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 3.0]]
    y = [1.0, 3.0, 4.0, 8.0]
    weighted = fit(phi, y, variances=[0.01, 0.01, 0.01, 0.04])
    scaled = fit([[10.0, 0.0], [10.0, 10.0], [10.0, 20.0], [5.0, 15.0]], [10.0, 30.0, 40.0, 40.0])
    assert weighted.normalised_rms > 1.0
    assert weighted.theta == pytest.approx(scaled.theta)
    assert weighted.covariance == pytest.approx(scaled.covariance)


def test_a_weighted_fit_closer_than_its_variances_allow_keeps_their_covariance():
    # the three rows above, each of variance 1: s^2 = 1/6 < 1 counts as 1, so the covariance is (X^T X)^-1:
    # var b = 1/Sxx = 1/2, var a = 1/3 + 1/2 = 5/6, cov = -mean x / Sxx = -1/2; with variance 1/100 each,
    # s^2 = (1/6) * 100 > 1 scales it as it comes: 100/6 * (X^T X)^-1 / 100
    inverse = np.array([[5 / 6, -1 / 2], [-1 / 2, 1 / 2]])
    close = fit([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]], [1.0, 3.0, 4.0], variances=[1.0, 1.0, 1.0])
    assert close.covariance == pytest.approx(inverse)
    assert close.normalised_rms == pytest.approx(math.sqrt(1 / 18))
    loose = fit([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]], [1.0, 3.0, 4.0], variances=[0.01, 0.01, 0.01])
    assert loose.covariance == pytest.approx(inverse / 6)


def test_a_parameter_the_rows_do_not_determine_has_an_infinite_variance():
    # columns 1 and 2 are proportional (R and kE at one constant speed); column 0 is free
    phi = [[1.0, 2.0, 4.0], [2.0, 2.0, 4.0], [3.0, 2.0, 4.0], [5.0, 2.0, 4.0]]
    result = fit(phi, [3.0, 4.0, 5.0, 7.1])
    assert np.isinf(result.covariance[1, 1]) and np.isinf(result.covariance[2, 2])
    assert np.isfinite(result.covariance[0, 0])
    assert result.theta[0] == pytest.approx(1.02, rel=0.05)


def test_rows_with_nan_are_left_out_and_too_few_rows_refused():
    result = fit([[1.0, 0.0], [1.0, math.nan], [1.0, 1.0], [1.0, 2.0]], [1.0, 9.0, 3.0, 4.0])
    assert result.rows == 3 and result.theta == pytest.approx([7 / 6, 3 / 2])
    with pytest.raises(ValueError, match="at least 2 rows"):
        fit([[1.0, 0.0]], [1.0])


@pytest.mark.parametrize("dof, table", [(1, 12.706), (2, 4.303), (3, 3.182), (5, 2.571), (10, 2.228),
                                        (30, 2.042), (1000, 1.962)])
def test_t_quantile_against_the_tables(dof, table):
    assert t_quantile(0.975, dof) == pytest.approx(table, abs=4e-3 if dof == 3 else 1e-3)
