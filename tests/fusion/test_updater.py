"""Joseph-form update: hand-worked case, information form, PSD property, NEES consistency."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fusion.predictor import cv_process_noise, cv_transition, predict, predict_many
from fusion.updater import H_POSITION, KalmanUpdater, update, update_many


def test_update_hand_worked():
    # Prior: P = F diag(1,1,1,1) F^T with dt = 1, q = 0, i.e. per axis [[2, 1], [1, 1]].
    x = np.array([0.0, 0.0, 1.0, 0.0])
    P = np.array([[2.0, 0, 1, 0], [0, 2, 0, 1], [1, 0, 1, 0], [0, 1, 0, 1]])
    z = np.array([3.0, -3.0])
    R = np.eye(2)
    # Per axis: S = 3, K = [2/3, 1/3]; y = (3, -3)
    # x: pos += 2/3 y, vel += 1/3 y;  P = P - K S K^T = [[2/3, 1/3], [1/3, 2/3]]
    x1, P1, y, S = update(x, P, z, R)
    np.testing.assert_allclose(y, [3.0, -3.0])
    np.testing.assert_allclose(S, 3 * np.eye(2))
    np.testing.assert_allclose(x1, [2.0, -2.0, 2.0, -1.0], atol=1e-14)
    third = 1 / 3
    expected = np.array([[2 * third, 0, third, 0], [0, 2 * third, 0, third],
                         [third, 0, 2 * third, 0], [0, third, 0, 2 * third]])
    np.testing.assert_allclose(P1, expected, atol=1e-14)


def _random_spd(rng, n=4, scale=1.0):
    A = rng.standard_normal((n, n)) * scale
    return A @ A.T + 0.05 * np.eye(n)


def test_update_matches_information_form():
    """P+^-1 = P^-1 + H^T R^-1 H,  x+ = P+ (P^-1 x + H^T R^-1 z)."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        P = _random_spd(rng, scale=2.0)
        x = rng.standard_normal(4) * 5
        R = _random_spd(rng, n=2, scale=0.7)
        z = rng.standard_normal(2) * 5
        x1, P1, _, _ = update(x, P, z, R)
        H = H_POSITION
        Ri = np.linalg.inv(R)
        Pinf = np.linalg.inv(np.linalg.inv(P) + H.T @ Ri @ H)
        xinf = Pinf @ (np.linalg.solve(P, x) + H.T @ Ri @ z)
        np.testing.assert_allclose(P1, Pinf, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(x1, xinf, rtol=1e-8, atol=1e-9)


def test_update_many_equals_filterpy_update():
    rng = np.random.default_rng(5)
    n = 9
    X = rng.standard_normal((n, 4)) * 3
    P = np.array([_random_spd(rng) for _ in range(n)])
    Z = rng.standard_normal((n, 2)) * 3
    R = np.array([_random_spd(rng, 2) for _ in range(n)])
    Xm, Pm, ym, Sm = update_many(X, P, Z, R)
    for j in range(n):
        xj, Pj, yj, Sj = update(X[j], P[j], Z[j], R[j])
        np.testing.assert_allclose(Xm[j], xj, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pm[j], Pj, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ym[j], yj, atol=1e-14)
        np.testing.assert_allclose(Sm[j], Sj, atol=1e-14)


def test_kalman_updater_uses_sigma_and_floor(make_measurement):
    up = KalmanUpdater(min_sigma_m=0.5)
    x, P = np.zeros(4), np.eye(4)
    _, P1, _, S = up.update(x, P, make_measurement(1.0, 1.0, sigma_m=2.0))
    np.testing.assert_allclose(S, 5 * np.eye(2))
    _, _, _, S0 = up.update(x, P, make_measurement(1.0, 1.0, sigma_m=0.0))  # floored to 0.5
    np.testing.assert_allclose(S0, 1.25 * np.eye(2))
    Xm, Pm, _, _ = up.update_many(x[None], P[None], [make_measurement(1.0, 1.0, sigma_m=2.0)])
    np.testing.assert_allclose(Pm[0], P1, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 40),
       log_sigma=st.floats(-3.0, 3.0), log_q=st.floats(-4.0, 2.0))
def test_covariance_stays_symmetric_psd(seed, n, log_sigma, log_q):
    rng = np.random.default_rng(seed)
    sigma, q = 10.0**log_sigma, 10.0**log_q
    x = np.zeros(4)
    P = np.diag([sigma**2, sigma**2, 25.0, 25.0])
    R = sigma**2 * np.eye(2)
    for _ in range(n):
        x, P = predict(x, P, float(rng.uniform(0.0, 5.0)), q)
        x, P, _, _ = update(x, P, rng.standard_normal(2) * 100, R)
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P).max()


def _nees_run(q_true, q_filter, n_runs=200, n_steps=40, dt=1.0, sigma=2.0, seed=7):
    """Run-averaged NEES per step of a CV filter on simulated CV targets (vectorised over runs)."""

    rng = np.random.default_rng(seed)
    F, L = cv_transition(dt), np.linalg.cholesky(cv_process_noise(dt, q_true))
    P0 = np.diag([sigma**2, sigma**2, 1.0, 1.0])
    truth = np.tile([0.0, 0.0, 1.0, 0.5], (n_runs, 1))
    X = truth + rng.standard_normal((n_runs, 4)) @ np.linalg.cholesky(P0).T
    P = np.broadcast_to(P0, (n_runs, 4, 4)).copy()
    R = np.broadcast_to(sigma**2 * np.eye(2), (n_runs, 2, 2))
    nees = []
    for _ in range(n_steps):
        truth = truth @ F.T + rng.standard_normal((n_runs, 4)) @ L.T
        Z = truth[:, :2] + sigma * rng.standard_normal((n_runs, 2))
        X, P = predict_many(X, P, dt, q_filter)
        X, P, _, _ = update_many(X, P, Z, R)
        e = X - truth
        nees.append(np.einsum("ni,ni->n", e, np.linalg.solve(P, e[:, :, None])[:, :, 0]).mean())
    return np.array(nees), n_runs


def _band(n_runs, dof=4, level=0.95):
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], dof * n_runs)
    return lo / n_runs, hi / n_runs


def test_nees_consistent_monte_carlo():
    """Correct model: run-averaged NEES within the 95% chi-square band at (nearly) every step."""
    nees, n = _nees_run(q_true=0.1, q_filter=0.1)
    lo, hi = _band(n)
    inside = np.mean((nees >= lo) & (nees <= hi))
    assert inside >= 0.85, (inside, nees)
    assert lo <= nees.mean() <= hi


def test_nees_detects_mismatched_model():
    """Negative control: a filter assuming 50x less process noise is overconfident and fails the band."""
    nees, n = _nees_run(q_true=0.1, q_filter=0.002)
    lo, hi = _band(n)
    assert np.mean((nees >= lo) & (nees <= hi)) < 0.5
    assert nees.mean() > hi
