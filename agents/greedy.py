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

``memory-greedy-rate`` keeps all of that and changes only how the goal is chosen: not
eq. (23)'s ``w_s G_i(f) + w_r sum P_R - w_d |mu|``, but the most expected detections *per
second* (:func:`rate_goal`),

    f* = argmax_f (w_s G_i(f) + w_r sum_{cells of mu_f} P_R) / (|x_f - x_i| / v_i + T),

with ``T`` the same horizon (one replan period) over which ``G_i`` is counted and "stay" at
``|x_f - x_i| = 0``. ``w_d`` is a price of probability per metre set for the paper's P_S, a
number in [0, 1]; on the memory ``G_i`` is an expected number of targets, of order 0.01-0.1
per cell, and the same ``w_d`` makes 25 m of travel outweigh most cells: the UGVs of
``memory-greedy`` sit (about 0.5 m/s on average in detection mode on ``sparse.toml``). The
rate has no price to set: a far cell wins when its gain grows faster than the time to get
there. (The channel to ``f*`` is eq. (23)'s with ``w_d = 0``; the travel time is the straight
line at top speed.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["DiskMatrix", "detect_probability", "discount", "disk_matrix", "greedy_gains", "rate_goal"]


def rate_goal(gain: ArrayLike, travel_s: ArrayLike, dwell_s: float, start: int, candidates: ArrayLike) -> int:
    """The cell of the highest expected detections per second: ``gain(f) / (travel(f) + dwell)``.

    ``gain``: what going to ``f`` and dwelling there for ``dwell_s`` is expected to bring (its
    ``G_i`` and the P_R on the way); ``travel_s``: the time to get there; "stay" (``start``) has
    no travel. Only ``candidates`` (and ``start``) compete; non-finite gains never win; ties go to
    "stay", then to the lowest index.

    >>> rate_goal([0.1, 0.5, 0.4], [0.0, 12.0, 4.0], 4.0, 0, [True, True, True])   # 0.025, 0.031, 0.05
    2
    """
    g = np.asarray(gain, dtype=float).reshape(-1)
    tr = np.asarray(travel_s, dtype=float).reshape(-1).copy()
    tr[start] = 0.0
    mask = np.asarray(candidates, dtype=bool).reshape(-1).copy()
    mask[start] = True
    rate = np.where(mask & np.isfinite(g), g / (tr + float(dwell_s)), -np.inf)
    best = int(np.argmax(rate))
    return start if rate[best] <= rate[start] else best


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


@dataclass(frozen=True)
class DiskMatrix:
    """Which points each cell's disk holds, in compressed rows: row ``c``'s points are
    ``indices[indptr[c]:indptr[c + 1]]``, ascending. numpy alone (a sensor process loads no
    scipy: ``tests/agents/test_decomposition.py``)."""

    indptr: NDArray[np.int64]
    indices: NDArray[np.int64]
    n_points: int

    def row_sums(self, rows: NDArray[np.intp], w: FloatArray) -> FloatArray:
        """``sum_{p in row} w[p]`` for each of ``rows``, each summed left to right."""
        start, stop = self.indptr[rows], self.indptr[rows + 1]
        out = np.zeros(len(rows))
        full = stop > start
        if full.any():
            vals = w[self.indices]
            # reduceat sums vals[start:next start]; rows are taken one segment each, so the
            # segments are given as (start, stop) pairs and every second sum is kept
            bounds = np.column_stack([start[full], stop[full]]).ravel()
            ext = np.append(vals, 0.0)
            out[full] = np.add.reduceat(ext, bounds)[::2]
        return out

    def toarray(self) -> FloatArray:
        """The dense 0/1 matrix (for tests and inspection)."""
        dense = np.zeros((len(self.indptr) - 1, self.n_points))
        rows = np.repeat(np.arange(len(self.indptr) - 1), np.diff(self.indptr))
        dense[rows, self.indices] = 1.0
        return dense


def disk_matrix(centroids: ArrayLike, points: ArrayLike, radius_m: float, chunk: int = 256) -> DiskMatrix:
    """``D[c, p] = 1`` where point ``p`` lies in the disk of radius ``radius_m`` about centroid ``c``.

    Cells, points and the radius of a sensor do not change during a game, so the matrix is
    built once, ``chunk`` cells at a time, by the exact test of :func:`_inside`
    (``|p - x|^2 <= r^2``, sensing's rule).

    >>> disk_matrix([[0.0, 0.0]], [[3.0, 4.0], [3.0, 4.1]], 5.0).toarray().tolist()
    [[1.0, 0.0]]
    """
    cen = np.asarray(centroids, dtype=float).reshape(-1, 2)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    counts = np.zeros(len(cen), dtype=np.int64)
    cols: list[NDArray[np.int64]] = []
    for lo in range(0, len(cen), chunk):
        sl = slice(lo, min(lo + chunk, len(cen)))
        inside = _inside(pts, cen[sl], np.full(sl.stop - sl.start, float(radius_m)))
        r, c = np.nonzero(inside)               # row-major: rows ascending, points ascending within
        counts[sl] = np.bincount(r, minlength=sl.stop - sl.start)
        cols.append(c.astype(np.int64))
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    indices = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    return DiskMatrix(indptr=indptr, indices=indices, n_points=len(pts))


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
                 chunk: int = 512, disks: DiskMatrix | None = None) -> FloatArray:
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
        out[idx] = disks.row_sums(idx, w)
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
