"""Kalman measurement update for position detections, Joseph form.

Measurement model ``z = H x + v``, ``H = [I_2 0]``, ``v ~ N(0, R)`` with
``R = sigma^2 I_2`` (:class:`fusion.base.Measurement`)::

    y = z - H x                         innovation
    S = H P H^T + R                     innovation covariance
    K = P H^T S^-1                      gain
    x <- x + K y
    P <- (I - K H) P (I - K H)^T + K R K^T      Joseph form

The Joseph form is used because it keeps ``P`` symmetric positive semi-definite
under rounding and for any gain, whereas ``(I - K H) P`` can lose symmetry and
definiteness after many updates with small ``R`` (Bucy & Joseph 1968; Bar-Shalom
et al. 2001, eq. 5.2.3-18). filterpy's module-level ``filterpy.kalman.update``
already implements exactly this form (``P = (I-KH)P(I-KH)' + KRK'`` in
``filterpy/kalman/kalman_filter.py``, filterpy 2.0), so :func:`update` calls it.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import update as _filterpy_update

from fusion.base import Measurement, Updater

__all__ = ["H_POSITION", "update", "update_many", "KalmanUpdater"]

#: Measurement matrix: detections observe position only.
H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])
H_POSITION.flags.writeable = False

_I4 = np.eye(4)


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Joseph-form Kalman update with a position measurement (filterpy's module-level update).

    Parameters
    ----------
    x : numpy.ndarray, shape (4,)
        Prior state.
    P : numpy.ndarray, shape (4, 4)
        Prior covariance.
    z : numpy.ndarray, shape (2,)
        Measured position.
    R : numpy.ndarray, shape (2, 2)
        Measurement noise covariance.

    Returns
    -------
    x, P : numpy.ndarray
        Posterior state and (re-symmetrised) covariance.
    innovation : numpy.ndarray, shape (2,)
        ``z - H x`` of the prior.
    S : numpy.ndarray, shape (2, 2)
        ``H P H^T + R`` of the prior.
    """
    z = np.asarray(z, dtype=float)
    innovation = z - x[:2]
    S = P[:2, :2] + R
    x1, P1 = _filterpy_update(x, P, z, R, H_POSITION)
    return x1, 0.5 * (P1 + P1.T), innovation, S


def update_many(X: np.ndarray, P: np.ndarray, Z: np.ndarray, R: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`update` over ``n`` independent (track, measurement) pairs.

    Same Joseph-form equations as :func:`update` (tested equal to it); used by the
    tracker so that one scan costs a handful of numpy calls.

    Parameters
    ----------
    X : numpy.ndarray, shape (n, 4)
    P : numpy.ndarray, shape (n, 4, 4)
    Z : numpy.ndarray, shape (n, 2)
    R : numpy.ndarray, shape (n, 2, 2)

    Returns
    -------
    X, P, innovation, S : numpy.ndarray
        Shapes (n, 4), (n, 4, 4), (n, 2), (n, 2, 2).
    """
    y = Z - X[:, :2]
    S = P[:, :2, :2] + R
    K = P[:, :, :2] @ np.linalg.inv(S)                      # K = P H^T S^-1, (n, 4, 2)
    X1 = X + (K @ y[:, :, None])[:, :, 0]
    A = np.broadcast_to(_I4, P.shape).copy()
    A[:, :, :2] -= K                                        # I - K H
    P1 = A @ P @ np.swapaxes(A, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    return X1, 0.5 * (P1 + np.swapaxes(P1, 1, 2)), y, S


class KalmanUpdater(Updater):
    """Thin wrapper mapping a :class:`~fusion.base.Measurement` to ``(z, R)``.

    Parameters
    ----------
    min_sigma_m : float
        Floor on the measurement standard deviation, so that a scenario with
        ``noise_std_m = 0`` does not make ``S`` singular.
    """

    def __init__(self, min_sigma_m: float = 1e-3) -> None:
        self.min_sigma_m = float(min_sigma_m)

    def sigma(self, measurement: Measurement) -> float:
        """Standard deviation used for ``measurement`` (floored)."""
        return max(measurement.sigma_m, self.min_sigma_m)

    def update(self, x: np.ndarray, P: np.ndarray, measurement: Measurement
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fuse one measurement into one track; see :func:`update`."""
        z = np.array([measurement.x_m, measurement.y_m])
        return update(x, P, z, self.sigma(measurement) ** 2 * np.eye(2))

    def update_many(self, X: np.ndarray, P: np.ndarray, measurements: list[Measurement]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fuse ``measurements[i]`` into track ``i`` for all ``i``; see :func:`update_many`."""
        Z = np.array([[m.x_m, m.y_m] for m in measurements], dtype=float).reshape(-1, 2)
        s2 = np.array([self.sigma(m) ** 2 for m in measurements], dtype=float)
        R = s2[:, None, None] * np.eye(2)
        return update_many(X, P, Z, R)
