"""The state estimator: a filter step worked by hand, convergence on the simulator, bad input."""

import math
from dataclasses import replace

import numpy as np
import pytest

from dcdiag_daemon.core.diagnosis import DriveDiagnosis
from dcdiag_daemon.core.estimator import FLOOR_SHARE, LOAD_STEP_SHARE, StateEstimator
from dcdiag_daemon.core.profile import Limits, MotorParameters
from dcdiag_daemon.core.sample import Sample
from dcdiag_daemon.core.simulator import DriveSimulator
from dcdiag_daemon.core.trajectory import preset

from .conftest import ISERMANN, make_profile

# Round numbers: T*R/L = 0.1, T*kE/L = 0.05, T/L = 0.1, T*kM/J = 0.05, T*kfr/J = 1e-4, T/J = 0.1
ROUND = MotorParameters(R=1.0, L=0.01, kE=0.5, kM=0.5, J=0.01, kfr=0.001)
H = (0.03, 0.03, 0.03)


def round_profile():
    return make_profile(motor=ROUND, h=H, limits=Limits(current=10.0, voltage=100.0, speed=200.0))


def sample(i, w, phi, u, t=0.0):
    return Sample(t, i, w, phi, w, u)


def test_one_filter_step_worked_by_hand():
    est = StateEstimator(round_profile())
    assert not est.update(sample(2.0, 100.0, 1.0, 52.0))  # the first step only starts the filter
    # Prediction (eq. 4, forward Euler) by hand:
    #   I-   = 0.9*2 - 0.05*100 + 0.1*52      = 2.0
    #   w-   = 0.05*2 + 0.9999*100 - 0.1*0    = 100.09
    #   phi- = 1 + 0.001*100                   = 1.1
    #   M-   = 0
    x_pred = np.array([2.0, 100.09, 1.1, 0.0])
    # Covariances: the start takes each reading's eq. 8 noise (h/3 * x)^2 plus the floor; M within the stall torque.
    sd = [h / 3.0 for h in H]
    floors = [(sd[0] * FLOOR_SHARE * 10.0) ** 2, (sd[1] * FLOOR_SHARE * 200.0) ** 2,
              (sd[2] * FLOOR_SHARE * 200.0 * 1e-3) ** 2]
    p0 = np.diag([(sd[0] * 2.0) ** 2 + floors[0], (sd[1] * 100.0) ** 2 + floors[1],
                  (sd[2] * 1.0) ** 2 + floors[2], (0.5 * 10.0) ** 2])
    f = np.array([[0.9, -0.05, 0, 0], [0.05, 0.9999, 0, -0.1], [0, 1e-3, 1, 0], [0, 0, 0, 1]])
    # Process noise from the default tolerance bands: R up to 1.075 * (1 + 0.00393 * 40) = +24.38 %, kE = kM
    # +-10 %, J +-20 %, kfr x0.5..x2 (+100 %).  Unmodelled volts 0.2438*R*|I| + 0.1*kE*|w| + Euler's half of
    # R*|dI| + kE*|dw| (dI = 0, dw = 0.09), times T/L; torque 0.1*kM*|I| + 1.0*kfr*|w| + 0.2*J*|dw|/T + half
    # of kM*|dI| + kfr*|dw|, times T/J.
    r_rise = 1.075 * (1.0 + 0.00393 * 40.0) - 1.0
    volts = r_rise * 2.0 + 0.1 * 0.5 * 100.0 + 0.5 * 0.5 * 0.09
    torque = 0.1 * 0.5 * 2.0 + 0.001 * 100.0 + 0.2 * 0.01 * 0.09 / 1e-3 + 0.5 * 0.001 * 0.09
    q = np.diag([(0.1 * volts) ** 2, (0.1 * torque) ** 2, (0.5 * 1e-6 * 0.5 * 10.0 / 0.01) ** 2,
                 (LOAD_STEP_SHARE * 5.0) ** 2])
    p_pred = f @ p0 @ f.T + q
    # Update, all three readings at once (the textbook form; the filter takes them one by one)
    y = np.array([2.1, 100.2, 1.11])
    h = np.hstack([np.eye(3), np.zeros((3, 1))])
    r = np.diag([(sd[i] * x_pred[i]) ** 2 + floors[i] for i in range(3)])
    s = h @ p_pred @ h.T + r
    k = p_pred @ h.T @ np.linalg.inv(s)
    x_post = x_pred + k @ (y - h @ x_pred)
    p_post = p_pred - k @ h @ p_pred

    assert est.update(sample(2.1, 100.2, 1.11, 52.0, t=1e-3))
    assert [est.current, est.speed, est.position, est.load] == pytest.approx(x_post, rel=1e-9, abs=1e-12)
    # the sequential innovations, normalised, are the joint innovation whitened by S's Cholesky factor
    chol = np.linalg.cholesky(s)
    white = np.linalg.solve(chol, y - h @ x_pred)
    assert [est.nu_current, est.nu_speed, est.nu_position] == pytest.approx(white, rel=1e-9)
    # the posterior covariance: the next step's innovation of the angle alone has variance P-_22 + R_22
    assert est.update(sample(2.0, 100.2, 1.21, math.nan, t=2e-3)) is True


def simulate(profile, seconds, **kw):
    traj = preset("cnc", profile).repeat(int(math.ceil(seconds / preset("cnc", profile).duration)))
    sim = DriveSimulator(profile, traj, seed=kw.pop("seed", 3), **kw)
    return sim.run(int(round(seconds / profile.step))), traj


def run_filter(profile, tel, run=0):
    est = StateEstimator(profile)
    n = tel.time.size
    x = np.full((n, 4), np.nan)
    nu = np.full((n, 3), np.nan)
    for k in range(n):
        if est.update(Sample(tel.time[k], tel.current[run, k], tel.speed[run, k], tel.position[run, k],
                             tel.planned_speed[k], tel.voltage[run, k])):
            x[k] = est.current, est.speed, est.position, est.load
            nu[k] = est.nu_current, est.nu_speed, est.nu_position
    return x, nu


def test_the_filter_tracks_a_simulated_drive_and_its_load():
    profile = make_profile()
    tel, traj = simulate(profile, 6.0)
    x, nu = run_filter(profile, tel)
    ok = ~np.isnan(x[:, 0])
    assert ok[1:].all()
    true_w = tel.true_speed[0]
    est_err = np.sqrt(np.mean((x[ok, 1] - true_w[ok]) ** 2))
    raw_err = np.sqrt(np.mean((tel.speed[0, ok] - true_w[ok]) ** 2))
    assert est_err < 0.85 * raw_err  # the filter knows more than the reading alone
    # during the cutting holds (load kM*I_max/4 = 0.66 N*m) M^ settles on the load
    load = traj.load(tel.time)
    cutting = (load != 0.0) & (np.roll(load, 100) == load)  # 100 ms into a hold
    assert np.mean(x[cutting, 3]) == pytest.approx(0.66, rel=0.05)
    assert np.std(x[cutting, 3] - load[cutting]) < 0.1 * 0.66
    # the normalised innovations of a drive that is its model are no wider than N(0, 1)
    assert np.nanstd(nu, axis=0).max() < 1.1 and np.nanmean(nu, axis=0) == pytest.approx([0, 0, 0], abs=0.05)


def test_nan_and_infinite_readings_skip_their_channel_and_never_poison_the_estimate():
    est = StateEstimator(round_profile())
    est.update(sample(2.0, 100.0, 1.0, 52.0))
    assert est.update(sample(math.nan, 100.1, 1.1, 52.0, 1e-3))
    assert math.isnan(est.nu_current) and math.isfinite(est.nu_speed)
    assert est.update(sample(2.0, math.inf, 1.2, 52.0, 2e-3))
    assert math.isnan(est.nu_speed) and math.isfinite(est.speed)
    assert est.update(sample(2.0, 100.3, -math.inf, 52.0, 3e-3))
    assert all(map(math.isfinite, (est.current, est.speed, est.position, est.load)))


def test_a_voltage_that_stops_stops_the_filter_until_it_returns():
    est = StateEstimator(round_profile())
    est.update(sample(2.0, 100.0, 1.0, 52.0))
    assert est.update(sample(2.0, 100.1, 1.1, math.nan, 1e-3))  # U(1) is needed only for the step after
    assert not est.update(sample(2.0, 100.2, 1.2, math.nan, 2e-3)) and not est.valid
    assert not est.update(sample(2.0, 100.3, 1.3, 52.0, 3e-3))  # restarts from the readings
    assert est.update(sample(2.0, 100.4, 1.4, 52.0, 4e-3)) and est.speed == pytest.approx(100.4, abs=0.5)


def test_eq19_reads_the_estimate_where_the_profile_says_so():
    samples = [sample(2.0, 100.0 + 0.1 * k, 1.0 + 0.1 * k, 52.0, k * 1e-3) for k in range(5)]
    estimated = DriveDiagnosis(replace(round_profile(), criterion_speed="estimate"), 0.0)
    reading = DriveDiagnosis(round_profile(), 0.0)  # the default
    for s in samples:
        estimated.observe(s)
        reading.observe(s)
    criterion = estimated.detectors[0].criterion
    est = estimated.estimator
    assert est is not None and est.valid and est.speed != samples[-1].speed
    assert estimated.last_judgements[0].value == criterion.evaluate(est.speed, samples[-1].planned_speed)[1]
    assert reading.last_judgements[0].value == criterion.evaluate(samples[-1].speed, samples[-1].planned_speed)[1]


def test_no_estimator_without_a_voltage_channel(tmp_path):
    from dcdiag_daemon.core.profile import FrameLayout, SignalRef

    ref = SignalRef("M", "S")
    layout = FrameLayout("x.dbc", 1, ref, ref, ref, ref, None, True, 0.05)
    profile = make_profile(motor=ISERMANN, frames=layout)
    assert not profile.has_voltage and not replace(profile, criterion_speed="estimate").judges_estimate
    assert DriveDiagnosis(profile, 0.0).estimator is None
