"""Constant-velocity prediction against the closed form, numerical integration and filterpy."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad_vec

from fusion.base import FusionConfigError, FusionInputError
from fusion.predictor import ConstantVelocityPredictor, cv_process_noise, cv_transition, predict, predict_many


def test_transition_by_hand():
    dt = 2.0
    F = np.array([[1, 0, 2, 0],
                  [0, 1, 0, 2],
                  [0, 0, 1, 0],
                  [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(cv_transition(dt), F)


def test_process_noise_by_hand():
    dt, q = 2.0, 0.3
    # dt^3/3 = 8/3, dt^2/2 = 2, dt = 2, all times q
    a, b, c = 0.3 * 8 / 3, 0.3 * 2, 0.3 * 2
    Q = np.array([[a, 0, b, 0],
                  [0, a, 0, b],
                  [b, 0, c, 0],
                  [0, b, 0, c]])
    np.testing.assert_allclose(cv_process_noise(dt, q), Q, rtol=0, atol=1e-15)


@pytest.mark.parametrize("dt", [0.1, 0.5, 1.0, 3.7])
def test_process_noise_matches_filterpy_and_integral(dt):
    q = 0.42
    # filterpy orders the state [x, vx, y, vy] unless order_by_dim=False gives [x, y, vx, vy]
    Qf = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=2, order_by_dim=False)
    np.testing.assert_allclose(cv_process_noise(dt, q), Qf, rtol=1e-12, atol=1e-15)
    # Q = int_0^dt F(s) G q G^T F(s)^T ds with G = [0 I]^T (acceleration drives velocity)
    G = np.vstack([np.zeros((2, 2)), np.eye(2)])
    Qi, _ = quad_vec(lambda s: cv_transition(s) @ G @ (q * G.T) @ cv_transition(s).T, 0.0, dt)
    np.testing.assert_allclose(cv_process_noise(dt, q), Qi, rtol=1e-10, atol=1e-14)


def test_predict_by_hand():
    x = np.array([1.0, 2.0, 3.0, -1.0])
    P = np.diag([1.0, 2.0, 0.5, 0.25])
    x1, P1 = predict(x, P, 2.0, 0.3)
    np.testing.assert_allclose(x1, [7.0, 0.0, 3.0, -1.0], atol=1e-15)
    # F P F^T for a diagonal P: pos var + dt^2 vel var, cross = dt * vel var
    FPF = np.array([[1 + 4 * 0.5, 0, 2 * 0.5, 0],
                    [0, 2 + 4 * 0.25, 0, 2 * 0.25],
                    [2 * 0.5, 0, 0.5, 0],
                    [0, 2 * 0.25, 0, 0.25]])
    np.testing.assert_allclose(P1, FPF + cv_process_noise(2.0, 0.3), atol=1e-14)


def test_predict_zero_dt_is_identity():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((4, 4))
    P = A @ A.T
    x = rng.standard_normal(4)
    x1, P1 = predict(x, P, 0.0, 1.0)
    np.testing.assert_allclose(x1, x, atol=0)
    np.testing.assert_allclose(P1, P, atol=1e-15)


def test_predict_many_equals_filterpy_predict():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((7, 4)) * 10
    A = rng.standard_normal((7, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(4)
    Xm, Pm = predict_many(X, P, 1.3, 0.2)
    for j in range(7):
        xj, Pj = predict(X[j], P[j], 1.3, 0.2)
        np.testing.assert_allclose(Xm[j], xj, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(Pm[j], Pj, rtol=1e-13, atol=1e-13)


def test_predictor_class_dispatch_and_validation():
    pr = ConstantVelocityPredictor(0.5)
    x = np.array([0.0, 0.0, 1.0, 1.0])
    P = np.eye(4)
    x1, P1 = pr.predict(x, P, 1.0)
    X1, PP1 = pr.predict(x[None], P[None], 1.0)
    np.testing.assert_allclose(X1[0], x1)
    np.testing.assert_allclose(PP1[0], P1)
    with pytest.raises(FusionInputError):
        pr.predict(x, P, -0.1)
    with pytest.raises(FusionConfigError):
        ConstantVelocityPredictor(0.0)


def test_covariance_growth_matches_monte_carlo():
    """P after predict equals the sample covariance of F x + w over sampled x ~ N(0, P), w ~ N(0, Q)."""
    rng = np.random.default_rng(3)
    P = np.array([[4.0, 0.5, 1.0, 0.0], [0.5, 3.0, 0.0, 0.5], [1.0, 0.0, 1.0, 0.2], [0.0, 0.5, 0.2, 2.0]])
    dt, q, n = 1.5, 0.8, 200_000
    xs = rng.multivariate_normal(np.zeros(4), P, n)
    ws = rng.multivariate_normal(np.zeros(4), cv_process_noise(dt, q), n)
    samples = xs @ cv_transition(dt).T + ws
    _, P1 = predict(np.zeros(4), P, dt, q)
    np.testing.assert_allclose(np.cov(samples.T), P1, rtol=0.03, atol=0.03)


@settings(max_examples=60, deadline=None)
@given(dts=st.lists(st.floats(0.0, 10.0), min_size=1, max_size=20), q=st.floats(1e-4, 10.0),
       seed=st.integers(0, 2**31 - 1))
def test_predicted_covariance_symmetric_psd(dts, q, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((4, 4))
    P = A @ A.T
    x = rng.standard_normal(4)
    for dt in dts:
        x, P = predict(x, P, dt, q)
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() >= -1e-9 * max(1.0, np.abs(P).max())
