"""Constant-velocity Kalman prediction (white-noise acceleration).

State ``x = [x_m, y_m, vx_mps, vy_mps]``. Between maneuvers the targets of the paper
move along straight lines with constant speed (eq. 3); the heading/speed jumps of
the Markov motion process are absorbed by continuous white-noise acceleration of
spectral density ``q`` [m^2/s^3] on each axis. Discretised over ``dt``::

    F = [[I, dt I],          Q = q [[dt^3/3 I, dt^2/2 I],
         [0,    I]]                 [dt^2/2 I,     dt I]]

(Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, Sec. 6.2.2.)
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import predict as _filterpy_predict

from fusion.base import FusionConfigError, FusionInputError, Predictor

__all__ = [
    "cv_transition",
    "cv_process_noise",
    "predict",
    "predict_many",
    "ConstantVelocityPredictor",
]

_I2 = np.eye(2)


def cv_transition(dt_s: float) -> np.ndarray:
    """State transition ``F(dt)`` of the constant-velocity model, shape (4, 4)."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt_s
    return F


def cv_process_noise(dt_s: float, q: float) -> np.ndarray:
    """Process noise ``Q(dt)`` of continuous white-noise acceleration, shape (4, 4)."""
    a, b, c = dt_s**3 / 3.0, dt_s**2 / 2.0, dt_s
    Q: np.ndarray = q * np.block([[a * _I2, b * _I2], [b * _I2, c * _I2]])
    return Q


def predict(x: np.ndarray, P: np.ndarray, dt_s: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Kalman prediction ``x <- F x``, ``P <- F P F^T + Q`` (filterpy's module-level predict).

    Parameters
    ----------
    x : numpy.ndarray, shape (4,)
        Posterior state at ``t``.
    P : numpy.ndarray, shape (4, 4)
        Posterior covariance at ``t``.
    dt_s : float
        Prediction interval (``>= 0``; 0 returns copies).
    q : float
        Acceleration spectral density [m^2/s^3].

    Returns
    -------
    x, P : numpy.ndarray
        Prior at ``t + dt_s``. ``P`` is re-symmetrised (rounding only).
    """
    x1, P1 = _filterpy_predict(x, P, cv_transition(dt_s), cv_process_noise(dt_s, q))
    return x1, 0.5 * (P1 + P1.T)


def predict_many(X: np.ndarray, P: np.ndarray, dt_s: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`predict` over a stack of tracks sharing one ``dt_s``.

    Same equations as :func:`predict` (tested equal to it); used by the tracker so
    that one scan costs one numpy call instead of one filterpy call per track.

    Parameters
    ----------
    X : numpy.ndarray, shape (m, 4)
    P : numpy.ndarray, shape (m, 4, 4)
    dt_s, q : float

    Returns
    -------
    X, P : numpy.ndarray, shapes (m, 4) and (m, 4, 4)
    """
    F = cv_transition(dt_s)
    X1 = X @ F.T
    P1 = F @ P @ F.T + cv_process_noise(dt_s, q)
    return X1, 0.5 * (P1 + np.swapaxes(P1, -1, -2))


class ConstantVelocityPredictor(Predictor):
    """Thin wrapper holding ``q`` around :func:`predict` / :func:`predict_many`.

    Parameters
    ----------
    q : float
        Acceleration spectral density [m^2/s^3], ``> 0``.
    """

    def __init__(self, q: float) -> None:
        if not q > 0.0:
            raise FusionConfigError(f"q: expected > 0, got {q}", name="q", value=q)
        self.q = float(q)

    def predict(self, x: np.ndarray, P: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Predict one track (``x`` of shape (4,)) or a stack (``x`` of shape (m, 4)) by ``dt_s``."""
        if dt_s < 0.0:
            raise FusionInputError(f"dt_s: expected >= 0 (no retrodiction), got {dt_s}", name="dt_s", value=dt_s)
        if np.ndim(x) == 2:
            return predict_many(x, P, dt_s, self.q)
        return predict(x, P, dt_s, self.q)
