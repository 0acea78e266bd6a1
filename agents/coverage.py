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
(``0`` for a disk containing ``p``, ``inf`` outside the heading cone). Two rules
integrate over the heading:

* :func:`leg_detection_probability` (one leg duration, its own breakpoints per point):
  a composite Gauss-Legendre rule whose breakpoints are the integrand's jumps and
  kinks -- the cone edges ``bearing +- alpha`` (where the error of an equal-step rule
  comes from) and the headings where ``s_i(theta) = v_min T`` or ``v_max T``. Its error
  is below 1e-4 where a 128-heading midpoint rule reaches 0.006 (bench/bench_coverage.py).
* P_S and Delta P_S (eqs. 19-20) need one heading grid shared by every point, sensor and
  candidate (Delta P_S combines the candidate's ``s`` with the others' order statistics
  heading by heading): a midpoint rule on ``n_theta`` headings (``N_THETA``; the planner
  ranks with 32). ``leg_detection_probability(..., n_theta=n)`` gives that rule too.

Sensors that cannot be reached (``||c - p|| - r > v_max T``) are culled first. The loops
are compiled (numba, :mod:`agents.coverage_kernels`).

P_S (eq. 19) integrates this against f_p (uniform over free space) and f_t (a PMF over
leg durations); Delta P_S (eq. 20) is the change of P_S when one sensor moves.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from agents import coverage_kernels as _k
from agents.errors import CoverageError

FloatArray = NDArray[np.float64]

N_THETA = 128  # headings of the midpoint rule


# --------------------------------------------------------------------------- the cones
def heading_cone_half_angle(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike) -> FloatArray:
    """eq. (7): alpha = asin(r / ||p_P - p_T||); pi where the point is inside the disk."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    d = np.hypot(rel[..., 0], rel[..., 1])
    r = np.asarray(r_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.arcsin(np.clip(r / np.where(d > 0, d, 1.0), -1.0, 1.0))
    return np.asarray(np.where(d <= r, math.pi, alpha), dtype=float)


def heading_cone_vectors(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """eqs. (8)-(9): the unit generators h (bearing rotated by +alpha) and l (by -alpha) of K_theta."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    d = np.hypot(rel[..., 0], rel[..., 1])[..., None]
    u = rel / np.where(d > 0, d, 1.0)
    a = np.minimum(heading_cone_half_angle(sensor_xy, r_m, point_xy), math.pi)[..., None]
    c, s = np.cos(a), np.sin(a)
    h = np.concatenate([c * u[..., :1] - s * u[..., 1:], s * u[..., :1] + c * u[..., 1:]], axis=-1)
    l_ = np.concatenate([c * u[..., :1] + s * u[..., 1:], -s * u[..., :1] + c * u[..., 1:]], axis=-1)
    return h, l_


def heading_in_cone(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike,
                    heading_rad: ArrayLike) -> NDArray[np.bool_]:
    """eq. (11): bearing - alpha <= theta <= bearing + alpha (angles wrapped)."""
    rel = np.asarray(sensor_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    phi = np.angle(np.exp(1j * (np.asarray(heading_rad, dtype=float) - bearing)))
    return np.asarray(np.abs(phi) <= heading_cone_half_angle(sensor_xy, r_m, point_xy) + 1e-12)


def velocity_bounds(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike, heading_rad: ArrayLike,
                    t_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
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


def velocity_cone_angles(v_min_mps: ArrayLike, v_max_mps: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """eq. (14): eta, mu = atan(1 / v) of the velocity cone generators (12)-(13)."""
    with np.errstate(divide="ignore"):
        return np.arctan(1.0 / np.asarray(v_min_mps, float)), np.arctan(1.0 / np.asarray(v_max_mps, float))


def velocity_cone_vectors(heading_rad: ArrayLike, eta_rad: ArrayLike,
                          mu_rad: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """eqs. (12)-(13): unit generators xi, omega of K_v in the velocity plane of heading theta."""
    th = np.asarray(heading_rad, float)[..., None]

    def gen(a: ArrayLike) -> FloatArray:
        a = np.asarray(a, float)[..., None]
        return np.concatenate([np.cos(th) * np.sin(np.pi / 2 - a), np.sin(th) * np.sin(np.pi / 2 - a),
                               np.cos(np.pi / 2 - a)], axis=-1)

    return gen(eta_rad), gen(mu_rad)


def opening_angle(u: ArrayLike, w: ArrayLike) -> FloatArray:
    """eqs. (16)-(17): the angle from generator ``u`` to ``w`` (0 if misordered, the Heaviside).

    The paper writes ``asin ||u x w||``, which equals this angle only below pi/2; atan2 of
    the cross and dot products is exact for every opening up to pi.
    """
    u_, w_ = np.asarray(u, float), np.asarray(w, float)
    if u_.shape[-1] == 3:
        s = np.linalg.norm(np.cross(u_, w_), axis=-1)
    else:
        s = u_[..., 0] * w_[..., 1] - u_[..., 1] * w_[..., 0]
    ang = np.arctan2(s, np.sum(u_ * w_, axis=-1))
    return np.asarray(np.where(s >= 0, ang, 0.0), dtype=float)


def psi(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike) -> FloatArray:
    """eq. (16): opening angle of K_theta, psi = 2 alpha."""
    h, l_ = heading_cone_vectors(sensor_xy, r_m, point_xy)
    inside = heading_cone_half_angle(sensor_xy, r_m, point_xy) >= math.pi
    return np.asarray(np.where(inside, 2 * math.pi, opening_angle(l_, h)), dtype=float)


def zeta(sensor_xy: ArrayLike, r_m: ArrayLike, point_xy: ArrayLike, heading_rad: ArrayLike,
         t_s: ArrayLike) -> FloatArray:
    """eq. (17): opening angle of K_v for heading theta: eta - mu (0 outside K_theta)."""
    lo, hi = velocity_bounds(sensor_xy, r_m, point_xy, heading_rad, t_s)
    eta, mu = velocity_cone_angles(lo, hi)
    out = np.asarray(eta - mu, dtype=float)
    return np.asarray(np.where(np.isnan(out), 0.0, out), dtype=float)


# --------------------------------------------------------------------------- legs
def _thetas(heading: tuple[float, float], n_theta: int) -> FloatArray:
    lo, hi = float(heading[0]), float(heading[1])
    if hi < lo:
        raise CoverageError(f"heading range ({lo}, {hi}): expected lo <= hi", name="heading range", value=(lo, hi))
    if hi == lo:
        return np.array([lo])
    return np.asarray(lo + (np.arange(n_theta) + 0.5) * (hi - lo) / n_theta, dtype=float)


def _check_speed(speed: tuple[float, float]) -> tuple[float, float]:
    vmin, vmax = float(speed[0]), float(speed[1])
    if vmax < vmin or vmin < 0:
        raise CoverageError(f"speed range ({vmin}, {vmax}): expected 0 <= v_min <= v_max", name="speed range",
                            value=(vmin, vmax))
    return vmin, vmax


def _f_speed(u: FloatArray, speed: tuple[float, float]) -> FloatArray:
    """F(u) = P(v >= u) for v uniform on [v_min, v_max]."""
    vmin, vmax = _check_speed(speed)
    if vmax == vmin:
        return (u <= vmax).astype(float)
    with np.errstate(invalid="ignore"):
        return np.asarray(np.clip((vmax - u) / (vmax - vmin), 0.0, 1.0), dtype=float)


def _duration_mix(prior: TrackPrior) -> tuple[FloatArray, FloatArray]:
    """G(s) = sum_j f_t(dt_j) F(s / dt_j) is piecewise linear in s: its breakpoints and values.

    One interpolation then replaces a clip per leg duration (same values up to rounding).
    """
    vmin, vmax = float(prior.speed_mps[0]), float(prior.speed_mps[1])
    xs = sorted({0.0, *(dt * vmin for dt in prior.durations_s), *(dt * vmax for dt in prior.durations_s)})
    xp = np.asarray(xs, dtype=float)
    fp = np.zeros_like(xp)
    for dt, pm in zip(prior.durations_s, prior.duration_pmf, strict=True):
        fp += pm * _f_speed(xp / dt, prior.speed_mps)
    return xp, fp


def _points(points: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))


def _sensors(sensors: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(np.asarray(sensors, dtype=float).reshape(-1, 3))


def near_distances(points: ArrayLike, sensors: ArrayLike, thetas: ArrayLike,
                   reach_m: float) -> tuple[FloatArray, NDArray[np.int64]]:
    """s_i(theta) for every point, reachable sensor and heading: (P, K, H), padded with inf.

    Returns ``(s, sensor_index)`` where ``sensor_index`` (P, K) is -1 for padding. (A
    reference in numpy; the probabilities below use the compiled order statistics.)
    """
    pts = _points(points)
    sen = _sensors(sensors)
    th = np.asarray(thetas, dtype=float).reshape(-1)
    P, N, H = len(pts), len(sen), len(th)
    if N == 0 or P == 0:
        return np.full((P, 0, H), np.inf), np.zeros((P, 0), dtype=np.int64)
    rel = sen[None, :, :2] - pts[:, None, :]                  # (P, N, 2)
    d = np.hypot(rel[..., 0], rel[..., 1])
    ok = d - sen[None, :, 2] <= reach_m
    counts = ok.sum(axis=1)
    K = max(int(counts.max()), 1)
    pi, si = np.nonzero(ok)                                   # reachable pairs, by point
    rank = np.arange(len(pi)) - (np.cumsum(counts) - counts)[pi]
    s = np.full((P, K, H), np.inf)
    idx = np.full((P, K), -1, dtype=np.int64)
    if len(pi):
        s[pi, rank] = _near_one(rel[pi, si], sen[si, 2], th)   # only the reachable pairs
        idx[pi, rank] = si
    return s, idx


def _near_one(rel: FloatArray, r: ArrayLike, thetas: FloatArray) -> FloatArray:
    """s(theta) of disks of radius r (scalar or (M,)) at relative positions ``rel`` (M, 2) = centre - point."""
    d = np.hypot(rel[:, 0], rel[:, 1])
    rr = np.broadcast_to(np.asarray(r, dtype=float), d.shape)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    alpha = np.arcsin(np.clip(rr / np.where(d > 0, d, 1.0), 0.0, 1.0))
    phi = (thetas[None, :] - bearing[:, None] + np.pi) % (2 * np.pi) - np.pi
    disc = (rr**2)[:, None] - (d[:, None] * np.sin(phi)) ** 2
    s = d[:, None] * np.cos(phi) - np.sqrt(np.maximum(disc, 0.0))
    s = np.where((np.abs(phi) <= alpha[:, None]) & (disc >= 0), np.maximum(s, 0.0), np.inf)
    return np.asarray(np.where((d <= rr)[:, None], 0.0, s), dtype=float)


def _grid_step(th: FloatArray) -> tuple[float, float]:
    """(lo, step) of a midpoint grid ``lo + (j + 1/2) step`` (step 0 for a single heading)."""
    if len(th) < 2:
        return float(th[0]), 0.0
    step = float(th[1] - th[0])
    return float(th[0] - 0.5 * step), step


def _order_stats(pts: FloatArray, sen: FloatArray, th: FloatArray, reach: float, k: int) -> FloatArray:
    """The k smallest near distances (P, k, H) (inf where fewer sensors reach), compiled."""
    if len(pts) == 0 or len(sen) == 0:
        return np.full((len(pts), k, len(th)), np.inf)
    lo, step = _grid_step(th)
    return np.asarray(_k.kth_near(pts, sen, np.cos(th), np.sin(th), float(reach), int(k), lo, step), dtype=float)


_LATTICE_TOL = 1e-9        # metres: a relative vector this close to the lattice is on it
_LATTICE_MAX_TABLE = 1 << 22  # entries of the per-vector table (32 MB)


#: a candidate set's content as a hashable key: its shape and the bytes of its coordinates
_CandKey = tuple[tuple[int, ...], bytes]


def _cand_key(cand: FloatArray) -> _CandKey:
    """What is pure in the candidates alone (their lattice, their map, which f_p points they reach)
    is memoised under this key, since a planner asks with the same cells every round."""
    return (cand.shape, cand.tobytes())


@functools.lru_cache(maxsize=64)
def _cand_step(key: _CandKey) -> float | None:
    """The lattice step g of :func:`_lattice` if the candidates' columns lie on a lattice of that step
    (``len >= 64``), else None: the part of :func:`_lattice` that depends on the candidates alone."""
    cand = np.frombuffer(key[1], dtype=float).reshape(key[0])
    if len(cand) < 64:
        return None
    steps = np.concatenate([np.diff(np.unique(cand[:, 0])), np.diff(np.unique(cand[:, 1]))])
    steps = steps[steps > _LATTICE_TOL]
    if not len(steps):
        return None
    g = float(steps.min())
    for col in (cand[:, 0], cand[:, 1]):
        q = (col - col[0]) / g
        if np.abs(q - np.round(q)).max() * g > _LATTICE_TOL:
            return None
    return g


def _lattice(cand: FloatArray, pts: FloatArray, R: float, H: int,
             ckey: _CandKey | None = None) -> tuple[float, float, float] | None:
    """(g, off_x, off_y) if every candidate - point vector is ``(i g + off_x, j g + off_y)``, else None.

    Cells and the f_p grid of the planner share such a lattice (g = the cell side when the
    f_p spacing is a multiple of it); then Delta P_S tabulates the candidate's cone once
    per relative vector instead of once per (candidate, point) pair. The candidates' part
    (their step, their columns on it) is memoised by their content (``ckey``).
    """
    if len(cand) < 64 or len(pts) == 0:
        return None
    g = _cand_step(ckey or _cand_key(cand))
    if g is None:
        return None
    n = int(math.ceil(R / g)) + 2
    if (2 * n + 1) ** 2 * H > _LATTICE_MAX_TABLE:
        return None
    for col in (pts[:, 0], pts[:, 1]):
        q = (col - col[0]) / g
        if np.abs(q - np.round(q)).max() * g > _LATTICE_TOL:
            return None
    off = cand[0] - pts[0]
    off = off - np.round(off / g) * g
    return g, float(off[0]), float(off[1])


def leg_detection_probability(points: ArrayLike, sensors: ArrayLike, heading: tuple[float, float],
                              speed: tuple[float, float], duration: float, k: int = 1, *,
                              n_theta: int | None = None) -> FloatArray:
    """Probability that the straight leg from each point enters >= k distinct FOV disks.

    Parameters
    ----------
    points : (P, 2) maneuver positions (AOI frame, metres).
    sensors : (N, 3) rows ``[x, y, r]`` of static FOV disks.
    heading : (lo, hi) radians; heading uniform on it.
    speed : (v_min, v_max) m/s; speed uniform on it.
    duration : leg length in seconds.
    k : how many distinct sensors must see the leg.
    n_theta : None (default): the edge-aware Gauss rule (breakpoints at the cone edges and
        at the speed limits, see the module docstring); an integer: the midpoint rule on
        that many headings, the one P_S (eq. 19) and Delta P_S (eq. 20) use.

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
    vmin, vmax = _check_speed(speed)
    pts, sen = _points(points), _sensors(sensors)
    if n_theta is None:
        lo, hi = float(heading[0]), float(heading[1])
        if hi < lo:
            raise CoverageError(f"heading range ({lo}, {hi}): expected lo <= hi", name="heading range",
                                value=(lo, hi))
        if len(pts) == 0 or len(sen) == 0:
            return np.zeros(len(pts))
        return np.asarray(_k.leg_probability_edges(pts, sen, lo, hi, vmin, vmax, float(duration), int(k),
                                                   EDGE_PIECE_RAD), dtype=float)
    th = _thetas(heading, n_theta)
    sk = _order_stats(pts, sen, th, vmax * float(duration), int(k))[:, -1, :]
    return np.asarray(_f_speed(sk / float(duration), speed).mean(axis=1), dtype=float)


EDGE_PIECE_RAD = math.pi / 16  # longest piece of the edge-aware rule (6 Gauss nodes each)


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


def free_space_points(aoi_size_m: float, spacing_m: float,
                      obstacles: Sequence[ArrayLike] = ()) -> tuple[FloatArray, FloatArray]:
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


def _norm_weights(weights: ArrayLike, n: int) -> FloatArray:
    w = np.asarray(weights, dtype=float).reshape(-1)
    if len(w) != n:
        raise CoverageError(f"weights: expected {n} values, got {len(w)}", name="weights", value=w)
    tot = w.sum()
    if not tot > 0:
        raise CoverageError("weights: expected a positive sum", name="weights", value=w)
    return np.asarray(w / tot, dtype=float)


def detection_probability(sensors: ArrayLike, free_points: ArrayLike, weights: ArrayLike, prior: TrackPrior,
                          k: int = 1, *, n_theta: int = N_THETA) -> float:
    """eq. (19): P_S(X) = sum_j f_t(dt_j) sum_p f_p(p) P_leg(p; X, dt_j) (midpoint rule on ``n_theta``)."""
    pts = _points(free_points)
    w = _norm_weights(weights, len(pts))
    th = _thetas(prior.heading_rad, n_theta)
    reach = prior.speed_mps[1] * max(prior.durations_s)
    sen = _sensors(sensors)
    if len(pts) == 0 or len(sen) == 0:
        return 0.0
    lo, step = _grid_step(th)
    # sum_j f_t(dt_j) F(s / dt_j) = G(s), the piecewise-linear mixture (one interpolation per heading)
    return float(_k.detection_sum(pts, w, sen, np.cos(th), np.sin(th), float(reach), int(k), lo, step,
                                  *_Mix.of(prior).args()))


class DetectionProbability:
    """eq. (19) of many layouts on one f_p: ``ps(sensors) == detection_probability(sensors, free_points,
    weights, prior, k, n_theta=n_theta)``, the same float.

    It keeps each point's heading sum for the last ``memory`` layouts it scored. A layout that
    differs from one of them in a few sensors (an optimiser's finite-difference probes move one
    coordinate at a time) recomputes only the points that one of those sensors reaches, before or
    after (the reach test of :func:`agents.coverage_kernels.kth_near`: a sensor that reaches a point
    in neither layout does not enter its order statistics), and the weighted sum over every point
    in the same order.
    """

    def __init__(self, free_points: ArrayLike, weights: ArrayLike, prior: TrackPrior, k: int = 1, *,
                 n_theta: int = N_THETA, memory: int = 4) -> None:
        self.pts = _points(free_points)
        self.w = _norm_weights(weights, len(self.pts))
        th = _thetas(prior.heading_rad, n_theta)
        self.H = len(th)
        self.k = int(k)
        self.reach = float(prior.speed_mps[1] * max(prior.durations_s))
        self._grid = _grid_step(th)
        self._trig = (np.cos(th), np.sin(th))
        self._mix = _Mix.of(prior).args()
        self.memory = max(int(memory), 1)
        self._recent: list[tuple[FloatArray, FloatArray]] = []   # (sensors, per-point heading sums), newest last

    def _sums(self, pts: FloatArray, sen: FloatArray) -> FloatArray:
        return np.asarray(_k.point_sums(pts, sen, *self._trig, self.reach, self.k, *self._grid, *self._mix),
                          dtype=float)

    def __call__(self, sensors: ArrayLike) -> float:
        sen = _sensors(sensors)
        if len(self.pts) == 0 or len(sen) == 0:
            return 0.0
        best, changed = -1, np.ones(len(sen), dtype=bool)
        for j, (old, _) in enumerate(self._recent):
            if old.shape == sen.shape:
                diff = np.any(old != sen, axis=1)
                if diff.sum() < changed.sum():
                    best, changed = j, diff
        if best < 0 or 2 * int(changed.sum()) > len(sen):
            sums = self._sums(self.pts, sen)
        else:
            old, sums = self._recent.pop(best)
            self._recent.append((old, sums))  # the layout scored from stays (an optimiser probes around it)
            sums = sums.copy()
            if changed.any():
                moved = np.ascontiguousarray(np.vstack([old[changed], sen[changed]]))
                hit = np.flatnonzero(_k.in_reach(self.pts, moved, self.reach))
                if len(hit):
                    sums[hit] = self._sums(np.ascontiguousarray(self.pts[hit]), sen)
        self._recent = [*self._recent[max(len(self._recent) + 1 - self.memory, 0):], (sen.copy(), sums)]
        return float(_k.weighted_mean(self.w, sums, self.H))


@dataclass(frozen=True)
class _Mix:
    """G(s) = sum_j f_t(dt_j) F(s / dt_j) in the form the compiled kernels take."""

    xp: FloatArray
    fp: FloatArray
    step: bool
    dts: FloatArray
    pmf: FloatArray
    vmax: float

    @classmethod
    def of(cls, prior: TrackPrior) -> _Mix:
        return _mix_of(prior)

    @classmethod
    def build(cls, prior: TrackPrior) -> _Mix:
        xp, fp = _duration_mix(prior)
        return cls(xp, fp, bool(prior.speed_mps[1] == prior.speed_mps[0]), np.asarray(prior.durations_s, float),
                   np.asarray(prior.duration_pmf, float), float(prior.speed_mps[1]))

    def args(self) -> tuple[Any, ...]:
        return (self.xp, self.fp, self.step, self.dts, self.pmf, self.vmax)

    def table(self, s: FloatArray) -> FloatArray:
        return np.asarray(_k.mix_table(np.ascontiguousarray(s), *self.args()), dtype=float)


@functools.lru_cache(maxsize=32)
def _mix_of(prior: TrackPrior) -> _Mix:
    """The mixture of a prior (a pure function of the frozen prior: memoised, the planner asks every round)."""
    return _Mix.build(prior)


def detection_gain(sensors: ArrayLike, i: int, candidates: ArrayLike, free_points: ArrayLike, weights: ArrayLike,
                   prior: TrackPrior, k: int = 1, *, n_theta: int = N_THETA, chunk: int = 64) -> FloatArray:
    """eq. (20): Delta P_S = P_S(X with sensor i at each candidate) - P_S(X), shape (C,).

    Sensor i only changes points within its reach ``R = r_i + v_max max(dt)``. With the
    others' order statistics ``s_(k)^{-i}`` (computed once),

        P_S(X_c) = P_S(X \\ i) + L(c),
        L(c) = sum_j f_t sum_{||p - c|| <= R} f_p [F(s_(k)^c / dt) - F(s_(k)^{-i} / dt)],
        s_(k)^c = min(max(s_c, s_(k-1)^{-i}), s_(k)^{-i})

    (the k-th smallest of the others' near distances with the candidate's added), so
    ``Delta P_S(c) = L(c) - L(p_i)``: only points within R of a candidate or of sensor i's
    own position are ever looked at, whatever the size of the AOI. ``chunk`` is kept for
    the signature (the compiled kernel needs no chunks).

    Candidates on a lattice shared with f_p (the planner's cells), k = 1: the candidate's cone
    is tabulated once per relative vector (memoised across calls) and the points walk to the
    candidates around them (:func:`agents.coverage_kernels.gain_scatter`), with the same sums
    in the same order as the per-candidate walks, so the same numbers to the last bit.
    """
    del chunk
    sen = _sensors(sensors)
    cand = _points(candidates)
    pts_all = _points(free_points)
    w_all = _norm_weights(weights, len(pts_all))
    others = np.ascontiguousarray(np.delete(sen, i, axis=0))
    r_i = float(sen[i, 2])
    th = _thetas(prior.heading_rad, n_theta)
    reach = prior.speed_mps[1] * max(prior.durations_s)
    R = r_i + reach
    ckey = _cand_key(cand)
    centres = np.ascontiguousarray(np.vstack([cand, sen[i:i + 1, :2]]))  # the candidates, then where i is now
    sub = np.flatnonzero(_within(pts_all, centres, float(R), ckey))
    pts, w = np.ascontiguousarray(pts_all[sub]), np.ascontiguousarray(w_all[sub])
    mix = _Mix.of(prior)
    s_o = _order_stats(pts, others, th, reach, int(k))
    B = mix.table(s_o[:, -1, :])                           # G(s_(k)) of the others
    A = mix.table(s_o[:, -2, :]) if k > 1 else B           # G(s_(k-1)); for k = 1 the kernels never read it
    lo, step = _grid_step(th)
    cos_t, sin_t = np.cos(th), np.sin(th)
    lat = _lattice(cand, pts, R, len(th), ckey)
    if lat is None:
        local = _k.gain_local(centres, pts, w, A, B, r_i, R, cos_t, sin_t, lo, step, k == 1, False, 1.0, 0.0, 0.0,
                              *mix.args())
    else:  # the candidates on the lattice; where sensor i stands now (anywhere) on its own
        ux = np.unique(pts[:, 0])
        dense = len(ux) < 2 or float(np.diff(ux).min()) <= 1.5 * lat[0]
        on_grid = (_walk_gain(centres[:-1], pts, w, B, r_i, R, lat, prior, n_theta, dense, ckey) if k == 1
                   else None)
        if on_grid is None:
            # k >= 2, or a lattice map too large: the walks per candidate (f_p on the cell lattice
            # itself: the tabulated vectors; f_p coarser than the cells: the points near each one)
            on_grid = (_k.gain_lattice(centres[:-1], pts, w, A, B, r_i, R, cos_t, sin_t, lo, step, k == 1, *lat,
                                       *mix.args()) if dense else
                       _k.gain_local(centres[:-1], pts, w, A, B, r_i, R, cos_t, sin_t, lo, step, k == 1, True, *lat,
                                     *mix.args()))
        near = _bucket_window(pts, centres[-1], R)
        Bn = np.ascontiguousarray(B[near])
        An = Bn if k == 1 else np.ascontiguousarray(A[near])
        local = np.append(
            on_grid,
            _k.gain_local(centres[-1:], np.ascontiguousarray(pts[near]), np.ascontiguousarray(w[near]), An, Bn, r_i,
                          R, cos_t, sin_t, lo, step, k == 1, False, 1.0, 0.0, 0.0, *mix.args()))
    return np.asarray(local[:-1] - local[-1], dtype=float)


def _bucket_window(pts: FloatArray, centre: FloatArray, R: float) -> NDArray[np.int64]:
    """The points :func:`agents.coverage_kernels.gain_local` can visit for one centre, as a subset on
    which it gives the same number: the points of the 5 x 5 buckets (side R / 2) around the centre,
    and a point of the least x and one of the least y (so the buckets are the same), in their order
    (so each bucket's points come in the same order, and the sum is the same sum)."""
    cell = 0.5 * R
    x0, y0 = pts[:, 0].min(), pts[:, 1].min()
    kx = ((pts[:, 0] - x0) / cell).astype(np.int64)
    ky = ((pts[:, 1] - y0) / cell).astype(np.int64)
    bx = math.floor((float(centre[0]) - x0) / cell)
    by = math.floor((float(centre[1]) - y0) / cell)
    keep = (np.abs(kx - bx) <= 2) & (np.abs(ky - by) <= 2)
    keep[int(np.argmin(pts[:, 0]))] = True
    keep[int(np.argmin(pts[:, 1]))] = True
    return np.flatnonzero(keep)


_WALK_MAP_SLACK = 1 << 16  # nodes of the candidates' lattice map beyond 4 per candidate before falling back


@functools.lru_cache(maxsize=8)
def _walk_table(r: float, n: int, g: float, offx: float, offy: float, prior: TrackPrior,
                n_theta: int) -> tuple[FloatArray, ...]:
    """The candidate's tabulated cone of :func:`agents.coverage_kernels.walk_table` (a pure function of
    its arguments, memoised: a planner asks for the same one every round; the arrays are shared, read-only)."""
    th = _thetas(prior.heading_rad, n_theta)
    lo, step = _grid_step(th)
    tables = _k.walk_table(r, n, g, offx, offy, np.cos(th), np.sin(th), lo, step, *_Mix.of(prior).args())
    for a in tables:
        a.flags.writeable = False
    return tuple(tables)


def _walk_gain(cand: FloatArray, pts: FloatArray, w: FloatArray, B: FloatArray, r_i: float, R: float,
               lat: tuple[float, float, float], prior: TrackPrior, n_theta: int, dense: bool,
               ckey: _CandKey | None = None) -> FloatArray | None:
    """L(c) (k = 1) of the lattice candidates by :func:`agents.coverage_kernels.gain_scatter` (the
    per-candidate walks' results, bit for bit), or None when the candidates' lattice map would be too large."""
    g, offx, offy = lat
    n = int(math.ceil(R / g)) + 2
    px0, py0 = float(pts[:, 0].min()), float(pts[:, 1].min())
    cm = _cand_map(ckey or _cand_key(cand), px0, py0, offx, offy, g, 4 * len(cand) + _WALK_MAP_SLACK)
    if cm is None:
        return None
    cmap, slot, ci0, cj0, cnj = cm
    M, J0, J1, cum, peak, rowmax = _walk_table(r_i, n, g, offx, offy, prior, n_theta)
    out = _k.gain_scatter(cand, pts, w, B, R, g, offx, offy, n, M, J0, J1, cum, peak, rowmax, dense, cmap, ci0,
                          cj0, cnj)
    return np.asarray(out[slot], dtype=float)  # a candidate that shares a node: the first one's value


@functools.lru_cache(maxsize=64)
def _cand_map(key: _CandKey, px0: float, py0: float, offx: float, offy: float,
              g: float, limit: int) -> tuple[NDArray[np.int64], NDArray[np.int64], int, int, int] | None:
    """The candidates' lattice map of :func:`agents.coverage_kernels.gain_scatter` (``cmap``, and per
    candidate the index of the candidate whose value it takes, ``ci0``, ``cj0``, ``cnj``), or None when it
    would have more than ``limit`` nodes: a pure function of its arguments (memoised; read-only arrays)."""
    cand = np.frombuffer(key[1], dtype=float).reshape(key[0])
    ci = np.floor((cand[:, 0] - px0 - offx) / g + 0.5).astype(np.int64)
    cj = np.floor((cand[:, 1] - py0 - offy) / g + 0.5).astype(np.int64)
    ci0, cj0 = int(ci.min()), int(cj.min())
    cni, cnj = int(ci.max()) - ci0 + 1, int(cj.max()) - cj0 + 1
    if cni * cnj > limit:
        return None
    slot = (ci - ci0) * cnj + (cj - cj0)
    nodes, first = np.unique(slot, return_index=True)
    cmap = np.full(cni * cnj, -1, dtype=np.int64)
    cmap[nodes] = first
    take = cmap[slot]
    cmap.flags.writeable = False
    take.flags.writeable = False
    return cmap, take, ci0, cj0, cnj


def _within(pts: FloatArray, centres: FloatArray, R: float, ckey: _CandKey) -> NDArray[np.bool_]:
    """:func:`agents.coverage_kernels.within` of the candidates (``centres[:-1]``, key ``ckey``) and
    the sensor's own position (``centres[-1]``): the same mask.

    ``within`` tests each point against the centres in the 3 x 3 cells (side R) around it on a
    grid whose origin is the centres' least x and least y. When the own position is not below
    either, that is the candidates' grid, so the mask is the candidates' (memoised) or the own
    position's own test on that grid; otherwise the whole call.
    """
    own = centres[-1]
    cand = centres[:-1]
    if not len(cand):
        return np.asarray(_k.within(pts, centres, R))
    x0, y0 = float(cand[:, 0].min()), float(cand[:, 1].min())
    if not (float(own[0]) >= x0 and float(own[1]) >= y0 and math.isfinite(R) and R > 0):
        return np.asarray(_k.within(pts, centres, R))
    mask = _cand_within(ckey, pts.shape, pts.tobytes(), R)
    R2 = (R + 1e-9) * (R + 1e-9)
    ox = int((float(own[0]) - x0) / R)
    oy = int((float(own[1]) - y0) / R)
    bx = np.floor((pts[:, 0] - x0) / R)
    by = np.floor((pts[:, 1] - y0) / R)
    dx = own[0] - pts[:, 0]
    dy = own[1] - pts[:, 1]
    found = (np.abs(bx - ox) <= 1) & (np.abs(by - oy) <= 1) & (dx * dx + dy * dy <= R2)
    return np.asarray(mask | found)


@functools.lru_cache(maxsize=64)
def _cand_within(key: _CandKey, shape: tuple[int, ...], pts: bytes, R: float) -> NDArray[np.bool_]:
    """:func:`agents.coverage_kernels.within` of the candidates alone (memoised, read-only)."""
    cand = np.frombuffer(key[1], dtype=float).reshape(key[0])
    mask = np.asarray(_k.within(np.frombuffer(pts, dtype=float).reshape(shape), np.ascontiguousarray(cand), R))
    mask.flags.writeable = False
    return mask


def cell_gains(sensors: ArrayLike, i: int, centroids: ArrayLike, candidates: ArrayLike, free_points: ArrayLike,
               weights: ArrayLike, prior: TrackPrior, k: int = 1, *, n_theta: int = N_THETA,
               fill: float = -1.0) -> FloatArray:
    """Delta P_S (eq. 20) of sensor i at the centroid of every candidate cell of its graph G_i, at once.

    Parameters
    ----------
    centroids : (C, 2) cell centroids of G_i.
    candidates : (C,) bool mask or integer indices of the cells to score (e.g. every free
        cell, for kappa_f over the whole graph).
    fill : the value of the cells not scored.

    Returns
    -------
    (C,) array: :func:`detection_gain` at the candidates' centroids, ``fill`` elsewhere.
    One call scores the whole graph (a 400 m AOI at 5 m cells is 6,400 cells): only the
    f_p points within reach of some candidate are looked at, and on the usual lattice
    (cells and f_p on one grid) each relative vector's cone is tabulated once.
    """
    cen = _points(centroids)
    idx = np.asarray(candidates)
    idx = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(np.int64).reshape(-1)
    out = np.full(len(cen), float(fill))
    if len(idx):
        out[idx] = detection_gain(sensors, i, cen[idx], free_points, weights, prior, k=k, n_theta=n_theta)
    return out
