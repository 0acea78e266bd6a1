"""Raw sensor observations from ground truth (paper Sec. II, sensing model).

Sensor ``i`` has a non-zero probability of detecting target ``j`` iff the
target's centre lies in its FOV disk ``D[p_i, r_i]`` (``|p_j - p_i| <= r_i``).
Inside the disk the target is detected with probability ``p_d``; a detection
yields ``z = p_j + w``, ``w ~ N(0, noise_std^2 I)``.  Each scan also holds
``Poisson(clutter_rate)`` false alarms uniform on the FOV disk intersected with
the AOI.  Points within a scan are shuffled so the truth order does not leak.

Draw order (fixed, for determinism): detection uniforms ``(N, M)``, noise for
the detections in row-major (sensor, target) order, clutter counts ``(N,)``,
clutter positions (vectorised rejection rounds), shuffle keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SensorScan", "observe", "sample_disk_in_aoi"]

_MAX_REJECTION_ROUNDS = 64


@dataclass(frozen=True, eq=False)
class SensorScan:
    """One scan of one sensor.

    Attributes
    ----------
    sensor_index : int
        Row of ``sensor_xy`` (or the matching entry of ``sensor_ids``).
    z : (K, 2) float array
        Measured positions, AOI frame, metres.
    truth_index : (K,) int array
        Target index of each point, ``-1`` for a false alarm (truth only; never
        give it to agents or fusion).
    """

    sensor_index: int
    z: np.ndarray
    truth_index: np.ndarray


def sample_disk_in_aoi(
    centers_xy: np.ndarray, radii_m: np.ndarray, aoi_size_m: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Uniform points on ``D[c_k, r_k] ∩ [0, L]^2``, one per row, by rejection.

    Rows whose disk does not meet the AOI, or that are still rejected after
    ``_MAX_REJECTION_ROUNDS`` rounds, are dropped.

    Returns
    -------
    xy : (K', 2) array
    kept : (K',) int array
        Row indices of ``centers_xy`` that got a point (increasing).
    """
    n = centers_xy.shape[0]
    out = np.empty((n, 2))
    done = np.zeros(n, dtype=bool)
    # A disk meets the closed square iff the nearest square point is within r.
    near = np.clip(centers_xy, 0.0, aoi_size_m)
    reachable = np.sum((near - centers_xy) ** 2, axis=1) <= radii_m**2
    todo = np.flatnonzero(reachable)
    for _ in range(_MAX_REJECTION_ROUNDS):
        if todo.size == 0:
            break
        rho = radii_m[todo] * np.sqrt(rng.random(todo.size))
        ang = rng.uniform(-np.pi, np.pi, todo.size)
        px = centers_xy[todo, 0] + rho * np.cos(ang)
        py = centers_xy[todo, 1] + rho * np.sin(ang)
        ok = (px >= 0.0) & (px <= aoi_size_m) & (py >= 0.0) & (py <= aoi_size_m)
        acc = todo[ok]
        out[acc, 0] = px[ok]
        out[acc, 1] = py[ok]
        done[acc] = True
        todo = todo[~ok]
    kept = np.flatnonzero(done)
    return out[kept], kept


def observe(
    sensor_xy: ArrayLike,
    fov_radius_m: ArrayLike,
    targets_xy: ArrayLike,
    active: ArrayLike,
    p_d: ArrayLike,
    noise_std_m: ArrayLike,
    clutter_rate: ArrayLike,
    aoi_size_m: float,
    rng: np.random.Generator,
    sensor_ids: ArrayLike | None = None,
) -> list[SensorScan]:
    """One scan for every sensor.

    Parameters
    ----------
    sensor_xy : (N, 2) array
        Sensor (FOV centre) positions.
    fov_radius_m : (N,) array or scalar
        FOV disk radii ``r_i``.
    targets_xy : (M, 2) array
        True target centres.
    active : (M,) bool array
        Inactive (captured / escaped) targets are never detected.
    p_d : scalar or (N,)
        Probability of detection inside the FOV.
    noise_std_m : scalar or (N,)
        Standard deviation of each measurement coordinate.
    clutter_rate : scalar or (N,)
        Mean number of false alarms per scan.
    aoi_size_m : float
        Side ``L``; false alarms lie in ``D_i ∩ [0, L]^2``.
    rng : numpy.random.Generator
    sensor_ids : (N,) int array, optional
        Values for ``SensorScan.sensor_index`` (default ``0 .. N-1``).

    Returns
    -------
    list of SensorScan
        ``N`` scans in sensor order (empty scans included).
    """
    S = np.asarray(sensor_xy, dtype=float).reshape(-1, 2)
    T = np.asarray(targets_xy, dtype=float).reshape(-1, 2)
    n, m = S.shape[0], T.shape[0]
    r = np.broadcast_to(np.asarray(fov_radius_m, dtype=float), (n,))
    pd = np.broadcast_to(np.asarray(p_d, dtype=float), (n,))
    sig = np.broadcast_to(np.asarray(noise_std_m, dtype=float), (n,))
    lam = np.broadcast_to(np.asarray(clutter_rate, dtype=float), (n,))
    act = np.broadcast_to(np.asarray(active, dtype=bool), (m,))
    ids = np.arange(n) if sensor_ids is None else np.asarray(sensor_ids, dtype=int).reshape(n)

    # FOV test: D_i(t) ∩ p_j(t) != ∅  <=>  |p_j - p_i| <= r_i
    d2 = np.sum((S[:, None, :] - T[None, :, :]) ** 2, axis=2)  # (N, M)
    in_fov = (d2 <= (r * r)[:, None]) & act[None, :]
    u = rng.random((n, m))
    det = in_fov & (u < pd[:, None])
    si, tj = np.nonzero(det)  # row-major: sorted by sensor, then target
    z_det = T[tj] + sig[si, None] * rng.standard_normal((si.size, 2))

    counts = rng.poisson(lam)
    ci = np.repeat(np.arange(n), counts)
    z_fa, kept = sample_disk_in_aoi(S[ci], r[ci], aoi_size_m, rng)
    ci = ci[kept]

    owner = np.concatenate([si, ci])
    z_all = np.concatenate([z_det, z_fa]) if owner.size else np.empty((0, 2))
    truth = np.concatenate([tj, np.full(ci.size, -1, dtype=int)]).astype(int)
    keys = rng.random(owner.size)
    order = np.lexsort((keys, owner))  # group by sensor, random order inside
    owner, z_all, truth = owner[order], z_all[order], truth[order]
    bounds = np.searchsorted(owner, np.arange(n + 1))
    return [
        SensorScan(int(ids[i]), z_all[bounds[i] : bounds[i + 1]], truth[bounds[i] : bounds[i + 1]])
        for i in range(n)
    ]
