"""Memory-greedy search: the strong baseline of ``paper-memory`` (strategy ``memory-greedy``).

Multi-robot search as it is usually coordinated: each sensor goes where it expects the
most *first detections* of targets no sensor has detected yet, under the search memory's
undetected-target intensity ``u`` (:mod:`agents.search_memory`), and the sensors take
turns by id (sequential greedy): sensor ``i`` discounts what the sensors before it, from
their published plans, will already see.

The gain of a candidate cell ``c`` of G_i for sensor ``i`` (FOV radius ``r_i``) is

    G_i(c) = sum_p u(p) q [|p - x_c| <= r_i] prod_{j < i} (1 - q [|p - g_j| <= r_j])

over the memory's lattice points ``p``, with ``x_c`` the centroid of ``c``, ``g_j`` the goal
(last waypoint) of sensor ``j``'s latest detection-mode plan, and ``q = 1 - (1 - p_d)^m``
the probability that a target standing inside a disk for the sensor's horizon of ``m``
scans (one replan period, ``planner.replan_period_s / game.dt_s``) is detected at least
once. ``G_i(c)`` is the expected number of first detections sensor ``i`` adds by
dwelling at ``c`` for its horizon, in the unit ``paper-memory``'s Delta P_S has once it is
weighted by the memory's mass. No heading cones, no k-coverage (eqs. 6-20), no X0*
(eq. 22): the sensors start where the scenario puts them. The channel to the goal is
eq. (23)'s with ``G_i`` in place of Delta P_S (same ``w_s``, ``w_r``, ``w_d``, same P_R of the
partial tracks' C-targets), so the comparison isolates the coverage model and its
coordination; pursuit, tracker and memory are ``paper-memory``'s.

Approximations: ``u`` is the intensity now, not at the arrival time; a target is taken to
stand still over the horizon; a lower-id sensor is assumed to be at its goal.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

__all__ = ["detect_probability", "discount", "disk_matrix", "greedy_gains"]


def detect_probability(p_d: float, scans: int) -> float:
    """``q = 1 - (1 - p_d)^m``: at least one detection in ``m`` scans of a target inside the disk.

    >>> detect_probability(0.9, 2)
    0.99
    """
    return float(1.0 - (1.0 - p_d) ** max(int(scans), 0))


def _inside(points: FloatArray, centres: FloatArray, radii: FloatArray) -> NDArray[np.bool_]:
    """``[a, b]``: point ``b`` inside disk ``a`` (``|p - x|^2 <= r^2``, sensing's rule)."""
    d2 = ((centres[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    return np.asarray(d2 <= (radii * radii)[:, None])


def disk_matrix(centroids: ArrayLike, points: ArrayLike, radius_m: float) -> sparse.csr_matrix:
    """``D[c, p] = 1`` where point ``p`` lies in the disk of radius ``radius_m`` about centroid ``c``.

    Cells, points and the radius of a sensor do not change during a game, so the matrix is
    built once; the k-d tree proposes the pairs within ``radius_m`` plus a margin, and the
    exact test of :func:`_inside` (``|p - x|^2 <= r^2``) decides each one.

    >>> disk_matrix([[0.0, 0.0]], [[3.0, 4.0], [3.0, 4.1]], 5.0).toarray().tolist()
    [[1.0, 0.0]]
    """
    cen = np.asarray(centroids, dtype=float).reshape(-1, 2)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    rows: list[int] = []
    cols: list[int] = []
    if len(pts) and len(cen):
        near = cKDTree(pts).query_ball_point(cen, r=radius_m * (1.0 + 1e-9) + 1e-9)
        for c, idx in enumerate(near):
            if not idx:
                continue
            ids = np.asarray(idx, dtype=np.int64)
            keep = ids[_inside(pts[ids], cen[c:c + 1], np.array([float(radius_m)]))[0]]
            rows += [c] * len(keep)
            cols += keep.tolist()
    data = np.ones(len(rows))
    return sparse.csr_matrix((data, (rows, cols)), shape=(len(cen), len(pts)))


def discount(points: ArrayLike, before: ArrayLike, q: float) -> FloatArray:
    """``prod_j (1 - q [p in disk_j])`` per point: the share of ``u`` the sensors before are not expected to find.

    ``before``: (J, 3) rows ``[x, y, r]``, the goals of the sensors before this one.

    >>> discount([[0.0, 0.0], [5.0, 0.0]], [[0.0, 0.0, 1.0], [0.0, 0.5, 1.0]], 0.5).tolist()
    [0.25, 1.0]
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    b = np.asarray(before, dtype=float).reshape(-1, 3)
    if not len(b):
        return np.ones(len(pts))
    hits = _inside(pts, b[:, :2], b[:, 2]).sum(axis=0)
    return np.asarray((1.0 - q) ** hits, dtype=float)


def greedy_gains(centroids: ArrayLike, candidates: ArrayLike, points: ArrayLike, intensity: ArrayLike,
                 radius_m: float, q: float, before: ArrayLike, *, fill: float = -1.0,
                 chunk: int = 512, disks: sparse.csr_matrix | None = None) -> FloatArray:
    """``G_i(c)`` (module docstring) at every candidate cell; ``fill`` elsewhere.

    Parameters
    ----------
    centroids : (C, 2) cell centroids of G_i.
    candidates : (C,) bool mask of the cells to score.
    points, intensity : the memory's lattice points (N, 2) and ``u`` there (N,).
    radius_m : this sensor's FOV radius.
    q : :func:`detect_probability` of this sensor's horizon.
    before : (J, 3) ``[x, y, r]`` goals of the sensors before this one (empty: none).
    disks : optional :func:`disk_matrix` of these centroids, points and radius (what a sensor
        builds once); without it the disks are tested here, ``chunk`` cells at a time.

    >>> g = greedy_gains([[0.0, 0.0], [10.0, 0.0]], [True, True], [[0.0, 0.5], [10.0, 0.0]],
    ...                  [2.0, 1.0], 1.0, 0.5, [[0.0, 0.0, 1.0]])
    >>> g.tolist()   # cell 0: 2.0 * 0.5 * (1 - 0.5); cell 1: 1.0 * 0.5
    [0.5, 0.5]
    """
    cen = np.asarray(centroids, dtype=float).reshape(-1, 2)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    w = np.asarray(intensity, dtype=float).reshape(-1) * q * discount(pts, before, q)
    idx = np.flatnonzero(np.asarray(candidates, dtype=bool))
    out = np.full(len(cen), float(fill))
    if disks is not None:
        out[idx] = disks[idx] @ w
        return out
    keep = w > 0
    pts, w = pts[keep], w[keep]
    r = np.full(1, float(radius_m))
    for lo in range(0, len(idx), chunk):
        sl = idx[lo:lo + chunk]
        if len(pts):
            inside = _inside(pts, cen[sl], np.repeat(r, len(sl)))
            out[sl] = inside.astype(float) @ w
        else:
            out[sl] = 0.0
    return out
