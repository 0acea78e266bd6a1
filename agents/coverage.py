"""Track coverage of unobserved Markov tracks (paper Section III-A, eqs. 6-20).

A Markov track is a sequence of straight legs (eq. 3). A leg that starts at the maneuver
point ``p`` with heading ``theta`` and speed ``v`` and lasts ``T`` seconds is the segment
``p -> p + v T [cos theta, sin theta]``. It *enters* the FOV disk ``D[c_i, r_i]`` iff

* ``theta`` lies in the heading cone ``K_theta`` of eqs. (7)-(9), (11): within
  ``alpha_i = asin(r_i / ||c_i - p||)`` of the bearing to ``c_i``; and
* ``v T >= s_i(theta)``, the distance to the near intersection of the ray with the disk,
  i.e. ``v >= v_min(theta)`` of eq. (15) at ``t = T`` (the velocity cone ``K_v``,
  eqs. 12-14).

The opening angles psi (16) and zeta (17) measure these cones, but their sums are not
normalised probabilities. What they stand for, and what is implemented here, is the
*normalised* measure: with heading uniform on ``[lo, hi]`` and speed uniform on
``[v_min, v_max]`` (the PDFs f_theta and f_v of the paper), the probability that the leg
enters at least ``k`` distinct disks,

    P(p) = 1/(hi - lo) * integral_lo^hi  F( s_(k)(theta) / T ) dtheta,
    F(u) = P(v >= u) = clip((v_max - u) / (v_max - v_min), 0, 1),

where ``s_(k)`` is the k-th smallest near-intersection distance over the sensors
(``0`` for a disk containing ``p``, ``inf`` outside the heading cone). The heading
integral is a midpoint rule on ``n_theta`` headings; sensors that cannot be reached
(``||c - p|| - r > v_max T``) are culled first.

P_S (eq. 19) integrates this against f_p (uniform over free space) and f_t (a PMF over
leg durations); Delta P_S (eq. 20) is the change of P_S when one sensor moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely

from agents.errors import CoverageError

N_THETA = 128  # headings of the midpoint rule


# --------------------------------------------------------------------------- the cones
def heading_cone_half_angle(sensor_xy, r_m, point_xy) -> np.ndarray:
    """eq. (7): alpha = asin(r / ||p_P - p_T||); pi where the point is inside the disk."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    d = np.hypot(rel[..., 0], rel[..., 1])
    r = np.asarray(r_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.arcsin(np.clip(r / np.where(d > 0, d, 1.0), -1.0, 1.0))
    return np.where(d <= r, math.pi, alpha)


def heading_cone_vectors(sensor_xy, r_m, point_xy) -> tuple[np.ndarray, np.ndarray]:
    """eqs. (8)-(9): the unit generators h (bearing rotated by +alpha) and l (by -alpha) of K_theta."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    d = np.hypot(rel[..., 0], rel[..., 1])[..., None]
    u = rel / np.where(d > 0, d, 1.0)
    a = np.minimum(heading_cone_half_angle(sensor_xy, r_m, point_xy), math.pi)[..., None]
    c, s = np.cos(a), np.sin(a)
    h = np.concatenate([c * u[..., :1] - s * u[..., 1:], s * u[..., :1] + c * u[..., 1:]], axis=-1)
    l_ = np.concatenate([c * u[..., :1] + s * u[..., 1:], -s * u[..., :1] + c * u[..., 1:]], axis=-1)
    return h, l_


def heading_in_cone(sensor_xy, r_m, point_xy, heading_rad) -> np.ndarray:
    """eq. (11): bearing - alpha <= theta <= bearing + alpha (angles wrapped)."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    phi = np.angle(np.exp(1j * (np.asarray(heading_rad, dtype=float) - bearing)))
    return np.abs(phi) <= heading_cone_half_angle(sensor_xy, r_m, point_xy) + 1e-12


def velocity_bounds(sensor_xy, r_m, point_xy, heading_rad, t_s) -> tuple[np.ndarray, np.ndarray]:
    """eq. (15): speeds for which the target at time ``t`` is inside the disk, for heading theta.

    With ``p = p_P - p_T``, ``along = p . (cos, sin)`` and ``perp = p x (cos, sin)``:
    ``v = (along -+ sqrt(r^2 - perp^2)) / t``. (The paper prints ``x sin + y cos`` under the
    root; the geometrically correct perpendicular component is ``x sin - y cos``.) NaN where
    theta is outside the heading cone; ``v_min`` is clipped at 0 when the point is inside.
    """
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    th = np.asarray(heading_rad, dtype=float)
    along = rel[..., 0] * np.cos(th) + rel[..., 1] * np.sin(th)
    perp = rel[..., 0] * np.sin(th) - rel[..., 1] * np.cos(th)
    disc = np.asarray(r_m, dtype=float) ** 2 - perp**2
    root = np.sqrt(np.where(disc >= 0, disc, np.nan))
    v_lo, v_hi = (along - root) / t_s, (along + root) / t_s
    v_hi = np.where(v_hi >= 0, v_hi, np.nan)
    return np.where(np.isnan(v_hi), np.nan, np.maximum(v_lo, 0.0)), v_hi


def velocity_cone_angles(v_min_mps, v_max_mps) -> tuple[np.ndarray, np.ndarray]:
    """eq. (14): eta, mu = atan(1 / v) of the velocity cone generators (12)-(13)."""
    with np.errstate(divide="ignore"):
        return np.arctan(1.0 / np.asarray(v_min_mps, float)), np.arctan(1.0 / np.asarray(v_max_mps, float))


def velocity_cone_vectors(heading_rad, eta_rad, mu_rad) -> tuple[np.ndarray, np.ndarray]:
    """eqs. (12)-(13): unit generators xi, omega of K_v in the velocity plane of heading theta."""
    th = np.asarray(heading_rad, float)[..., None]

    def gen(a):
        a = np.asarray(a, float)[..., None]
        return np.concatenate([np.cos(th) * np.sin(np.pi / 2 - a), np.sin(th) * np.sin(np.pi / 2 - a),
                               np.cos(np.pi / 2 - a)], axis=-1)

    return gen(eta_rad), gen(mu_rad)


def opening_angle(u, w) -> np.ndarray:
    """eqs. (16)-(17): the angle from generator ``u`` to ``w`` (0 if misordered, the Heaviside).

    The paper writes ``asin ||u x w||``, which equals this angle only below pi/2; atan2 of
    the cross and dot products is exact for every opening up to pi.
    """
    u, w = np.asarray(u, float), np.asarray(w, float)
    if u.shape[-1] == 3:
        s = np.linalg.norm(np.cross(u, w), axis=-1)
    else:
        s = u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]
    ang = np.arctan2(s, np.sum(u * w, axis=-1))
    return np.where(s >= 0, ang, 0.0)


def psi(sensor_xy, r_m, point_xy) -> np.ndarray:
    """eq. (16): opening angle of K_theta, psi = 2 alpha."""
    h, l_ = heading_cone_vectors(sensor_xy, r_m, point_xy)
    inside = heading_cone_half_angle(sensor_xy, r_m, point_xy) >= math.pi
    return np.where(inside, 2 * math.pi, opening_angle(l_, h))


def zeta(sensor_xy, r_m, point_xy, heading_rad, t_s) -> np.ndarray:
    """eq. (17): opening angle of K_v for heading theta: eta - mu (0 outside K_theta)."""
    lo, hi = velocity_bounds(sensor_xy, r_m, point_xy, heading_rad, t_s)
    eta, mu = velocity_cone_angles(lo, hi)
    out = np.asarray(eta - mu, dtype=float)
    return np.where(np.isnan(out), 0.0, out)


# --------------------------------------------------------------------------- legs
def _thetas(heading: tuple[float, float], n_theta: int) -> np.ndarray:
    lo, hi = float(heading[0]), float(heading[1])
    if hi < lo:
        raise CoverageError(f"heading range ({lo}, {hi}): expected lo <= hi", name="heading range", value=(lo, hi))
    if hi == lo:
        return np.array([lo])
    return lo + (np.arange(n_theta) + 0.5) * (hi - lo) / n_theta


def _f_speed(u: np.ndarray, speed: tuple[float, float]) -> np.ndarray:
    """F(u) = P(v >= u) for v uniform on [v_min, v_max]."""
    vmin, vmax = float(speed[0]), float(speed[1])
    if vmax < vmin or vmin < 0:
        raise CoverageError(f"speed range ({vmin}, {vmax}): expected 0 <= v_min <= v_max", name="speed range",
                            value=(vmin, vmax))
    if vmax == vmin:
        return (u <= vmax).astype(float)
    with np.errstate(invalid="ignore"):
        return np.clip((vmax - u) / (vmax - vmin), 0.0, 1.0)


def _duration_mix(prior: "TrackPrior") -> tuple[np.ndarray, np.ndarray]:
    """G(s) = sum_j f_t(dt_j) F(s / dt_j) is piecewise linear in s: its breakpoints and values.

    One ``np.interp`` then replaces a clip per leg duration (same values up to rounding).
    """
    vmin, vmax = float(prior.speed_mps[0]), float(prior.speed_mps[1])
    xs = sorted({0.0, *(dt * vmin for dt in prior.durations_s), *(dt * vmax for dt in prior.durations_s)})
    xp = np.asarray(xs, dtype=float)
    fp = sum(pm * _f_speed(xp / dt, prior.speed_mps) for dt, pm in zip(prior.durations_s, prior.duration_pmf))
    return xp, np.asarray(fp, dtype=float)


def _mix(s: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """G(s) of :func:`_duration_mix` (G(inf) = 0: beyond every leg's reach)."""
    out = np.interp(s, xp, fp)
    return np.where(np.isinf(s), fp[-1], out)


def near_distances(points, sensors, thetas, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """s_i(theta) for every point, reachable sensor and heading: (P, K, H), padded with inf.

    Returns ``(s, sensor_index)`` where ``sensor_index`` (P, K) is -1 for padding.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    sen = np.asarray(sensors, dtype=float).reshape(-1, 3)
    P, N, H = len(pts), len(sen), len(thetas)
    if N == 0 or P == 0:
        return np.full((P, 0, H), np.inf), np.zeros((P, 0), dtype=int)
    rel = sen[None, :, :2] - pts[:, None, :]                  # (P, N, 2)
    d = np.hypot(rel[..., 0], rel[..., 1])
    ok = d - sen[None, :, 2] <= reach_m
    counts = ok.sum(axis=1)
    K = max(int(counts.max()), 1)
    pi, si = np.nonzero(ok)                                   # reachable pairs, by point
    rank = np.arange(len(pi)) - (np.cumsum(counts) - counts)[pi]
    s = np.full((P, K, H), np.inf)
    idx = np.full((P, K), -1, dtype=int)
    if len(pi):
        s[pi, rank] = _near_one(rel[pi, si], sen[si, 2], thetas)   # only the reachable pairs
        idx[pi, rank] = si
    return s, idx


def _near_one(rel: np.ndarray, r, thetas: np.ndarray) -> np.ndarray:
    """s(theta) of disks of radius r (scalar or (M,)) at relative positions ``rel`` (M, 2) = centre - point."""
    d = np.hypot(rel[:, 0], rel[:, 1])
    r = np.broadcast_to(np.asarray(r, dtype=float), d.shape)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    alpha = np.arcsin(np.clip(r / np.where(d > 0, d, 1.0), 0.0, 1.0))
    phi = (thetas[None, :] - bearing[:, None] + np.pi) % (2 * np.pi) - np.pi
    disc = (r**2)[:, None] - (d[:, None] * np.sin(phi)) ** 2
    s = d[:, None] * np.cos(phi) - np.sqrt(np.maximum(disc, 0.0))
    s = np.where((np.abs(phi) <= alpha[:, None]) & (disc >= 0), np.maximum(s, 0.0), np.inf)
    return np.where((d <= r)[:, None], 0.0, s)


def _kth(s: np.ndarray, k: int) -> np.ndarray:
    """k-th smallest along axis 1 (inf if fewer than k)."""
    K = s.shape[1]
    if k > K:
        return np.full((s.shape[0], s.shape[2]), np.inf)
    if k == 1:
        return s.min(axis=1)
    return np.partition(s, k - 1, axis=1)[:, k - 1, :]


def leg_detection_probability(points, sensors, heading, speed, duration, k=1, *, n_theta: int = N_THETA) -> np.ndarray:
    """Probability that the straight leg from each point enters >= k distinct FOV disks.

    Parameters
    ----------
    points : (P, 2) maneuver positions (AOI frame, metres).
    sensors : (N, 3) rows ``[x, y, r]`` of static FOV disks.
    heading : (lo, hi) radians; heading uniform on it.
    speed : (v_min, v_max) m/s; speed uniform on it.
    duration : leg length in seconds.
    k : how many distinct sensors must see the leg.

    Returns
    -------
    (P,) probabilities. This is the normalised measure that the paper's opening angles
    psi (16) and zeta (17) stand for (their sums are not probabilities); see the module
    docstring.

    Examples
    --------
    >>> float(leg_detection_probability([[0.0, 0.0]], [[0.0, 0.0, 1.0]], (0, 1), (1, 2), 1.0)[0])
    1.0
    >>> float(leg_detection_probability([[0.0, 0.0]], [[10.0, 0.0, 1.0]], (-0.01, 0.01), (1, 1), 5.0)[0])
    0.0
    """
    if k < 1:
        raise CoverageError(f"k: expected >= 1, got {k}", name="k", value=k)
    if not duration > 0:
        raise CoverageError(f"duration: expected > 0, got {duration}", name="duration", value=duration)
    th = _thetas(heading, n_theta)
    reach = float(speed[1]) * float(duration)
    s, _ = near_distances(points, sensors, th, reach)
    sk = _kth(s, k)
    return _f_speed(sk / float(duration), speed).mean(axis=1)


# --------------------------------------------------------------------------- P_S
@dataclass(frozen=True)
class TrackPrior:
    """What is known of unobserved tracks (eqs. 18-19)."""

    heading_rad: tuple[float, float]   # heading uniform on (lo, hi): f_theta
    speed_mps: tuple[float, float]     # speed uniform: f_v
    durations_s: tuple[float, ...]     # leg durations Delta t_j
    duration_pmf: tuple[float, ...]    # f_t, sums to 1

    def __post_init__(self) -> None:
        if len(self.durations_s) != len(self.duration_pmf) or not self.durations_s:
            raise CoverageError("TrackPrior: durations_s and duration_pmf must be non-empty and of equal length",
                                name="duration_pmf", value=self.duration_pmf)
        if abs(sum(self.duration_pmf) - 1.0) > 1e-9 or min(self.duration_pmf) < 0:
            raise CoverageError("TrackPrior: duration_pmf must be non-negative and sum to 1", name="duration_pmf",
                                value=self.duration_pmf)


def free_space_points(aoi_size_m: float, spacing_m: float, obstacles: Sequence[np.ndarray] = ()) -> tuple[np.ndarray, np.ndarray]:
    """f_p: grid points (cell centres of ``spacing_m``) outside every obstacle, equal weights."""
    n = max(int(math.ceil(aoi_size_m / spacing_m - 1e-9)), 1)
    step = aoi_size_m / n
    g = (np.arange(n) + 0.5) * step
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    keep = np.ones(len(pts), dtype=bool)
    for o in obstacles:
        keep &= ~shapely.intersects_xy(shapely.Polygon(np.asarray(o, dtype=float)), pts[:, 0], pts[:, 1])
    pts = pts[keep]
    w = np.full(len(pts), 1.0 / max(len(pts), 1))
    return pts, w


def _norm_weights(weights, n: int) -> np.ndarray:
    w = np.asarray(weights, dtype=float).reshape(-1)
    if len(w) != n:
        raise CoverageError(f"weights: expected {n} values, got {len(w)}", name="weights", value=w)
    tot = w.sum()
    if not tot > 0:
        raise CoverageError("weights: expected a positive sum", name="weights", value=w)
    return w / tot


def detection_probability(sensors, free_points, weights, prior: TrackPrior, k: int = 1, *, n_theta: int = N_THETA) -> float:
    """eq. (19): P_S(X) = sum_j f_t(dt_j) sum_p f_p(p) P_leg(p; X, dt_j)."""
    pts = np.asarray(free_points, dtype=float).reshape(-1, 2)
    w = _norm_weights(weights, len(pts))
    th = _thetas(prior.heading_rad, n_theta)
    reach = prior.speed_mps[1] * max(prior.durations_s)
    s, _ = near_distances(pts, sensors, th, reach)
    sk = _kth(s, k)
    total = 0.0
    for dt, pm in zip(prior.durations_s, prior.duration_pmf):
        total += pm * float(w @ _f_speed(sk / dt, prior.speed_mps).mean(axis=1))
    return total


def detection_gain(sensors, i: int, candidates, free_points, weights, prior: TrackPrior, k: int = 1, *,
                   n_theta: int = N_THETA, chunk: int = 64) -> np.ndarray:
    """eq. (20): Delta P_S = P_S(X with sensor i at each candidate) - P_S(X), shape (C,).

    Sensor i only changes points within its reach ``R = r_i + v_max max(dt)``. With the
    others' order statistics ``s_(k)^{-i}`` (computed once),

        P_S(X_c) = P_S(X \\ i) + L(c),
        L(c) = sum_j f_t sum_{||p - c|| <= R} f_p [F(s_(k)^c / dt) - F(s_(k)^{-i} / dt)],
        s_(k)^c = min(max(s_c, s_(k-1)^{-i}), s_(k)^{-i})

    (the k-th smallest of the others' near distances with the candidate's added), so
    ``Delta P_S(c) = L(c) - L(p_i)``: only points within R of a candidate or of sensor i's
    own position are ever looked at, whatever the size of the AOI.
    """
    sen = np.asarray(sensors, dtype=float).reshape(-1, 3)
    cand = np.asarray(candidates, dtype=float).reshape(-1, 2)
    pts_all = np.asarray(free_points, dtype=float).reshape(-1, 2)
    w_all = _norm_weights(weights, len(pts_all))
    others = np.delete(sen, i, axis=0)
    r_i = float(sen[i, 2])
    th = _thetas(prior.heading_rad, n_theta)
    reach = prior.speed_mps[1] * max(prior.durations_s)
    R = r_i + reach
    centres = np.vstack([cand, sen[i:i + 1, :2]])           # the candidates, then where i is now
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(centres).query(pts_all, distance_upper_bound=R + 1e-9)
    sub = np.flatnonzero(np.isfinite(dist))
    pts, w = pts_all[sub], w_all[sub]
    s_o, _ = near_distances(pts, others, th, reach)
    b = _kth(s_o, k)                                       # s_(k) of the others
    a = _kth(s_o, k - 1) if k > 1 else np.full_like(b, -np.inf)
    xp, fp = _duration_mix(prior)
    if prior.speed_mps[1] == prior.speed_mps[0]:   # a step, not piecewise linear: per duration
        def mix(x: np.ndarray) -> np.ndarray:
            return sum(pm * _f_speed(x / dt, prior.speed_mps) for dt, pm in zip(prior.durations_s, prior.duration_pmf))
    else:
        def mix(x: np.ndarray) -> np.ndarray:
            return _mix(x, xp, fp)
    base_o = mix(b).mean(axis=1)                                # (P,)
    local = np.zeros(len(centres))
    # centres x nearby points, in chunks of centres
    for lo in range(0, len(centres), chunk):
        cc = centres[lo:lo + chunk]
        dx = pts[None, :, 0] - cc[:, None, 0]
        dy = pts[None, :, 1] - cc[:, None, 1]
        near = np.hypot(dx, dy) <= R + 1e-9
        ci, pi = np.nonzero(near)
        if len(ci) == 0:
            continue
        rel = np.stack([-dx[ci, pi], -dy[ci, pi]], axis=1)   # centre - point
        # s_c depends only on the relative vector: on a lattice (cells vs f_p grid) the
        # pairs share few distinct vectors, so the cone geometry is computed once for each
        q = np.round(rel, 9)                                # nanometre bins: exact for our purposes
        key = q[:, 0] + 1j * q[:, 1]
        _uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
        s_c = _near_one(rel[first], r_i, th)[inv.reshape(-1)]
        sk = np.minimum(np.maximum(s_c, a[pi]), b[pi])
        gain = mix(sk).mean(axis=1) - base_o[pi]
        local[lo:lo + chunk] += np.bincount(ci, weights=gain * w[pi], minlength=len(cc))
    return local[:-1] - local[-1]
