"""Chi-square gating and global-nearest-neighbour (GNN) association of one sensor scan.

For track ``j`` (prior ``x_j``, ``P_j``) and detection ``i`` (``z_i``, ``sigma_i``)::

    y_ij  = z_i - H x_j,           S_ij = H P_j H^T + sigma_i^2 I_2
    d2_ij = y_ij^T S_ij^-1 y_ij                      (squared Mahalanobis distance)
    gate:   d2_ij <= chi2_2^-1(P_G)                  (2 degrees of freedom)
    cost:   c_ij = d2_ij / 2 + ln det(2 pi S_ij) / 2 (negative log-likelihood)

The assignment minimises the total cost over the gated pairs, each detection being
either assigned to one track or *missed* (left unassigned, it will start a new
track) at a miss cost; a track takes at most one detection of a scan. It is solved
exactly by ``scipy.optimize.linear_sum_assignment`` on the cost matrix augmented by
one dummy "miss" column per detection.

Miss cost: with ``miss_cost_nll=None`` (default) the miss cost of detection ``i``
is the largest *gate-boundary* cost over the tracks it gates with,
``max_j (G/2 + ln det(2 pi S_ij)/2)``, so any single gated pair is preferred to a
miss and a detection is left unassigned only when the tracks in its gate are better
used by other detections. A finite ``miss_cost_nll`` instead sets a fixed cost
(the log-likelihood ratio against "new target or clutter", ``-ln beta`` for a
new-target-plus-clutter density ``beta`` per m^2).

Scans are associated one at a time (the tracker runs them in sensor-id order); the
detections of a scan are taken in the order given (the tracker sorts them by
``(t_s, sensor_id, detection_id)``), so the result never depends on set or dict
order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from fusion.base import Association, Associator, FusionConfigError, Measurement

__all__ = ["chi2_gate", "gate_costs", "gnn_assign", "GNNAssociator"]

_LOG_2PI = math.log(2.0 * math.pi)


def chi2_gate(probability: float, dof: int = 2) -> float:
    """Gate threshold ``G`` on ``d2``: the ``probability`` quantile of chi-square(``dof``).

    For 2 degrees of freedom this is ``-2 ln(1 - probability)``.

    >>> round(chi2_gate(0.99), 6)
    9.21034
    """
    if not 0.0 < probability < 1.0:
        raise FusionConfigError(f"gate probability: expected in (0, 1), got {probability}",
                                name="gate_probability", value=probability)
    if dof == 2:
        return -2.0 * math.log1p(-probability)
    from scipy.stats import chi2  # noqa: PLC0415 - scipy.stats is heavy to import; only for dof != 2

    return float(chi2.ppf(probability, dof))


def gate_costs(x_pos: np.ndarray, P_pos: np.ndarray, z: np.ndarray, sigma: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distances and ``ln det(2 pi S)`` for all (detection, track) pairs.

    Parameters
    ----------
    x_pos : numpy.ndarray, shape (m, 2)
        Predicted track positions.
    P_pos : numpy.ndarray, shape (m, 2, 2)
        Their position covariances.
    z : numpy.ndarray, shape (n, 2)
        Detected positions.
    sigma : numpy.ndarray, shape (n,)
        Detection standard deviations.

    Returns
    -------
    d2, logdet : numpy.ndarray, shape (n, m)
        ``y^T S^-1 y`` and ``ln det(2 pi S)``, with ``S = P_pos + sigma^2 I``.
    """
    s2 = (sigma * sigma)[:, None]                      # (n, 1)
    a = P_pos[None, :, 0, 0] + s2                      # S = [[a, b], [b, d]], (n, m)
    b = P_pos[None, :, 0, 1]
    d = P_pos[None, :, 1, 1] + s2
    det = a * d - b * b
    y0 = z[:, None, 0] - x_pos[None, :, 0]
    y1 = z[:, None, 1] - x_pos[None, :, 1]
    d2 = (d * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / det   # closed-form 2x2 inverse
    return d2, 2.0 * _LOG_2PI + np.log(det)


def gnn_assign(cost: np.ndarray, miss_cost: np.ndarray) -> tuple[list[tuple[int, int]], list[int]]:
    """Optimal one-to-one assignment of detections (rows) to tracks (columns) with misses.

    Parameters
    ----------
    cost : numpy.ndarray, shape (n, m)
        Pair costs; ``inf`` marks a pair outside the gate.
    miss_cost : numpy.ndarray, shape (n,)
        Finite cost of leaving detection ``i`` unassigned.

    Returns
    -------
    pairs : list of (int, int)
        ``(detection, track)`` pairs, sorted by detection.
    unassigned : list of int
        Detections left unassigned, ascending.

    Notes
    -----
    Minimises ``sum(cost[i, j] for pairs) + sum(miss_cost[i] for unassigned)``
    exactly: the matrix ``[cost | diag(miss_cost)]`` (off-diagonal dummies ``inf``)
    always has a feasible complete row assignment, which
    ``scipy.optimize.linear_sum_assignment`` finds.
    """
    n, m = cost.shape
    if n == 0:
        return [], []
    if not np.all(np.isfinite(miss_cost)):
        raise FusionConfigError("miss costs must be finite", name="miss_cost")
    dummy = np.full((n, n), np.inf)
    np.fill_diagonal(dummy, miss_cost)
    rows, cols = linear_sum_assignment(np.hstack([cost, dummy]))
    pairs: list[tuple[int, int]] = []
    unassigned: list[int] = []
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if j < m:
            pairs.append((i, j))
        else:
            unassigned.append(i)
    return pairs, unassigned


class GNNAssociator(Associator):
    """Chi-square gate + GNN assignment (see module docstring).

    Parameters
    ----------
    gate_probability : float
        Probability ``P_G`` that the true detection of a track falls in its gate.
    miss_cost_nll : float or None
        Fixed miss cost in nats, or ``None`` for the gate-boundary rule.
    min_sigma_m : float
        Floor on detection standard deviations (as in the updater).
    """

    def __init__(self, gate_probability: float = 0.999, miss_cost_nll: float | None = None,
                 min_sigma_m: float = 1e-3) -> None:
        self.gate_probability = float(gate_probability)
        self.gate_d2 = chi2_gate(self.gate_probability, 2)
        if miss_cost_nll is not None and not math.isfinite(miss_cost_nll):
            raise FusionConfigError(f"miss_cost_nll: expected a finite number or None, got {miss_cost_nll}",
                                    name="miss_cost_nll", value=miss_cost_nll)
        self.miss_cost_nll = miss_cost_nll
        self.min_sigma_m = float(min_sigma_m)

    def associate(self, x: np.ndarray, P: np.ndarray, measurements: Sequence[Measurement],
                  miss_cost_nll: float | None = None, track_cost_nll: np.ndarray | None = None
                  ) -> Association:
        """Associate one scan's ``measurements`` with tracks (stacked priors ``x`` (m, 4), ``P`` (m, 4, 4)).

        ``miss_cost_nll`` overrides the associator's miss cost for this scan (the tracker
        passes ``-ln max(lambda / p_D, rho)``: a detection joins a track only if the track
        explains it better than clutter or a new target would, see :mod:`fusion.existence`).
        ``track_cost_nll`` (m,) is added to the pair costs of each track: with ``-ln r_j``
        the cost is ``-ln(r_j g)``, the likelihood that the detection is track ``j``'s
        target's (JIPDA's association weight), so a doubtful track does not take a
        detection from a confirmed one.

        Returns
        -------
        Association
            ``pairs`` as ``(track_index, detection_index)``, sorted by detection.
        """
        n, m = len(measurements), len(x)
        if n == 0 or m == 0:
            return Association((), tuple(range(n)), tuple(range(m)))
        z = np.array([[d.x_m, d.y_m] for d in measurements], dtype=float)
        sigma = np.maximum(np.array([d.sigma_m for d in measurements], dtype=float), self.min_sigma_m)
        d2, logdet = gate_costs(x[:, :2], P[:, :2, :2], z, sigma)
        gated = d2 <= self.gate_d2
        cost = np.where(gated, 0.5 * (d2 + logdet), np.inf)
        if track_cost_nll is not None:
            cost = cost + np.asarray(track_cost_nll, dtype=float).reshape(1, m)
        fixed = self.miss_cost_nll if miss_cost_nll is None else miss_cost_nll
        if fixed is not None and not math.isfinite(fixed):
            raise FusionConfigError(f"miss_cost_nll: expected a finite number or None, got {fixed}",
                                    name="miss_cost_nll", value=fixed)
        if fixed is None:
            boundary = np.where(gated, 0.5 * (self.gate_d2 + logdet), -np.inf)
            miss = boundary.max(axis=1)
            miss = np.where(np.isfinite(miss), miss, 0.0)   # ungated rows: any finite value
        else:
            miss = np.full(n, float(fixed))
        pairs, unassigned = gnn_assign(cost, miss)
        used = {j for _, j in pairs}
        return Association(
            pairs=tuple((j, i) for i, j in pairs),
            unassigned_detections=tuple(unassigned),
            unassigned_tracks=tuple(j for j in range(m) if j not in used),
        )
