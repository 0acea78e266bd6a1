"""Independent checks of agents.coverage (paper Section III-A, eqs. 6-20).

The reference for the leg detection probability is a Monte Carlo written here from the
definition: draw heading and speed, build the segment ``p -> p + v T (cos, sin)``, and
test it against every FOV disk with exact segment-disk geometry (closest point of the
segment to the centre). Hand-worked values come from the closed forms derived in the
docstrings below. All randomness goes through seeded ``numpy.random.Generator``s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from agents import coverage
from agents import coverage_kernels as kern
from agents.coverage import (
    TrackPrior,
    detection_gain,
    detection_probability,
    free_space_points,
    heading_cone_half_angle,
    heading_cone_vectors,
    heading_in_cone,
    leg_detection_probability,
    psi,
    velocity_bounds,
    velocity_cone_angles,
    velocity_cone_vectors,
    zeta,
)

MC_SAMPLES = 100_000     # standard error <= 0.5 / sqrt(1e5) = 0.0016: 0.01 leaves room for the quadrature
MC_TOL = 0.01


# --------------------------------------------------------------------------- references
def mc_leg_probability(points, sensors, heading, speed, duration, k, rng, n=MC_SAMPLES, chunk=20_000):
    """Monte Carlo of P(leg enters >= k distinct disks), exact segment-disk test."""
    pts = np.asarray(points, float)
    sen = np.asarray(sensors, float)
    c = sen[None, None, :, :2] - pts[:, None, None, :]                                   # (P, 1, N, 2)
    hits = np.zeros(len(pts))
    for m in np.diff(np.append(np.arange(0, n, chunk), n)):
        th = rng.uniform(heading[0], heading[1], size=(len(pts), m))
        v = rng.uniform(speed[0], speed[1], size=(len(pts), m))
        d = (v * duration)[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)      # (P, m, 2)
        dd = np.maximum((d * d).sum(-1), 1e-300)[..., None]                              # (P, m, 1)
        t = np.clip((c * d[:, :, None, :]).sum(-1) / dd, 0.0, 1.0)                       # (P, m, N)
        gap = t[..., None] * d[:, :, None, :] - c                                        # closest point - centre
        hit = (gap**2).sum(-1) <= sen[None, None, :, 2] ** 2
        hits += (hit.sum(-1) >= k).sum(axis=1)
    return hits / n


def fixed_length_single_disk(D, r, s):
    """P(leg of length s from a point at distance D > r enters the disk), heading uniform on a circle.

    The leg with heading phi off the bearing reaches the disk iff |phi| <= alpha =
    asin(r / D) and s >= D cos(phi) - sqrt(r^2 - D^2 sin^2 phi). Its end lies on the
    circle when D^2 + s^2 - 2 D s cos(phi) = r^2, so for D - r <= s <= sqrt(D^2 - r^2)
    the hit set is |phi| <= phi*(s) = acos((D^2 + s^2 - r^2) / (2 D s)); beyond
    sqrt(D^2 - r^2) every heading of the cone hits. P = |hit set| / (2 pi).
    """
    if s < D - r:
        return 0.0
    if s >= math.sqrt(D * D - r * r):
        return math.asin(r / D) / math.pi
    return math.acos((D * D + s * s - r * r) / (2 * D * s)) / math.pi


def random_case(seed):
    """A random leg problem: 1-6 disks, points near them (one inside a FOV), varied priors."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    sensors = np.column_stack([rng.uniform(0, 30, (n, 2)), rng.uniform(2.0, 12.0, n)])
    kind = seed % 4
    if kind == 0:
        heading = (-math.pi, math.pi)
    elif kind == 1:
        lo = rng.uniform(-math.pi, math.pi)
        heading = (lo, lo + math.pi)
    elif kind == 2:
        lo = rng.uniform(-math.pi, math.pi)
        heading = (lo, lo + 0.05)                          # narrow heading range
    else:
        lo = rng.uniform(-math.pi, math.pi)
        heading = (lo, lo + rng.uniform(0.3, 2.0))
    v_min = rng.uniform(0.2, 1.0)
    speed = (v_min, v_min + 1e-3) if seed % 3 == 0 else (v_min, v_min + rng.uniform(0.1, 1.0))  # near-equal speeds
    duration = rng.uniform(5.0, 30.0)
    k = int(rng.integers(1, min(n, 3) + 1))
    # points outside the disks within a leg's reach of some edge, plus one inside a FOV
    idx = rng.integers(0, n, 9)
    ang = rng.uniform(0, 2 * math.pi, 9)
    dist = sensors[idx, 2] + rng.uniform(0.02, 1.0, 9) * speed[1] * duration
    pts = sensors[idx, :2] + dist[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    inside = sensors[0, :2] + 0.5 * sensors[0, 2] * np.array([math.cos(ang[0]), math.sin(ang[0])])
    pts = np.vstack([pts, inside])
    return pts, sensors, heading, speed, duration, k


# --------------------------------------------------------------------------- leg probability vs Monte Carlo
@pytest.mark.parametrize("seed", range(14))
def test_leg_probability_matches_monte_carlo(seed):
    pts, sensors, heading, speed, duration, k = random_case(seed)
    got = leg_detection_probability(pts, sensors, heading, speed, duration, k=k)
    ref = mc_leg_probability(pts, sensors, heading, speed, duration, k, np.random.default_rng(1000 + seed))
    assert got.shape == (len(pts),)
    bad = np.abs(got - ref) > MC_TOL
    assert not bad.any(), (
        f"seed={seed} k={k} heading={heading} speed={speed} T={duration}\n"
        f"sensors={sensors.tolist()}\npoints={pts[bad].tolist()}\nexpected(MC)={ref[bad]} got={got[bad]}")


@pytest.mark.parametrize("k", [1, 2, 3])
def test_leg_probability_matches_monte_carlo_on_an_overlapping_cluster(k):
    """Three overlapping disks (every k is reachable), full and half heading ranges."""
    sensors = np.array([[20.0, 20.0, 6.0], [27.0, 22.0, 5.0], [23.0, 28.0, 8.0]])
    rng = np.random.default_rng(7)
    pts = rng.uniform(0.0, 45.0, (8, 2))
    for heading in [(-math.pi, math.pi), (0.3, 0.3 + math.pi)]:
        got = leg_detection_probability(pts, sensors, heading, (0.4, 1.1), 20.0, k=k)
        ref = mc_leg_probability(pts, sensors, heading, (0.4, 1.1), 20.0, k, rng)
        bad = np.abs(got - ref) > MC_TOL
        assert not bad.any(), f"k={k} heading={heading} points={pts[bad].tolist()} expected={ref[bad]} got={got[bad]}"


# --------------------------------------------------------------------------- hand-worked values
def test_point_inside_a_fov_is_always_detected():
    p = leg_detection_probability([[1.0, 2.0], [0.0, 0.0]], [[0.0, 0.0, 3.0]], (0.0, 1.0), (0.1, 0.2), 1.0)
    np.testing.assert_allclose(p, [1.0, 1.0])


def test_unreachable_disk_is_never_detected():
    # the nearest edge is 20 - 5 = 15 m away, legs are at most 1 m/s * 10 s = 10 m
    p = leg_detection_probability([[0.0, 0.0]], [[20.0, 0.0, 5.0]], (-math.pi, math.pi), (0.5, 1.0), 10.0)
    assert p[0] == 0.0


@pytest.mark.parametrize("D,r", [(20.0, 10.0), (30.0, 5.0), (12.0, 11.0)])
def test_long_legs_see_the_whole_heading_cone(D, r):
    """All legs longer than sqrt(D^2 - r^2): P = 2 alpha / 2 pi = asin(r / D) / pi."""
    T = 10.0
    v_min = math.sqrt(D * D - r * r) / T + 0.01
    expected = math.asin(r / D) / math.pi
    for bearing in (0.0, 1.0, -2.5):
        c = D * np.array([math.cos(bearing), math.sin(bearing)])
        sensors = [[c[0], c[1], r]]
        full = (-math.pi, math.pi)
        fine = leg_detection_probability([[0.0, 0.0]], sensors, full, (v_min, v_min + 1), T, n_theta=8192)
        assert fine[0] == pytest.approx(expected, abs=1e-3)
        coarse = leg_detection_probability([[0.0, 0.0]], sensors, (-math.pi, math.pi), (v_min, v_min + 1), T)
        assert coarse[0] == pytest.approx(expected, abs=MC_TOL)


@pytest.mark.parametrize("s", [10.5, 12.0, 15.0, 17.0])
def test_fixed_length_legs_closed_form(s):
    """D = 20, r = 10, equal min and max speed: P = acos((D^2 + s^2 - r^2) / (2 D s)) / pi."""
    D, r, T = 20.0, 10.0, 10.0
    expected = fixed_length_single_disk(D, r, s)
    got = leg_detection_probability([[0.0, 0.0]], [[D, 0.0, r]], (-math.pi, math.pi), (s / T, s / T), T, n_theta=8192)
    assert got[0] == pytest.approx(expected, abs=1e-3)
    assert expected == pytest.approx({10.5: 0.0687, 12.0: 0.1241, 15.0: 0.1609, 17.0: 0.1666}[s], abs=1e-4)


def test_uniform_speed_is_the_average_of_the_fixed_length_closed_form():
    """Speed uniform on [v1, v2]: P = 1/(s2 - s1) * integral_{s1}^{s2} P_fixed(s) ds (quadrature)."""
    D, r, T, v1, v2 = 20.0, 10.0, 8.0, 1.0, 2.4          # legs of 8 to 19.2 m straddle D - r and sqrt(D^2 - r^2)
    expected = quad(lambda s: fixed_length_single_disk(D, r, s), v1 * T, v2 * T, points=[D - r, math.sqrt(300)])[0]
    expected /= (v2 - v1) * T
    got = leg_detection_probability([[0.0, 0.0]], [[0.0, D, r]], (-math.pi, math.pi), (v1, v2), T, n_theta=8192)
    assert got[0] == pytest.approx(expected, abs=1e-3)


def test_restricted_heading_range_closed_form():
    """Heading uniform on (-0.2, 0.3), leg 10.5 m, disk at bearing 0: hit set |phi| <= phi*.

    phi* = acos((400 + 110.25 - 100) / 420) = 0.21587; P = (0.21587 + 0.2) / 0.5.
    """
    phi = math.acos((400 + 10.5**2 - 100) / 420)
    expected = (phi + 0.2) / 0.5
    got = leg_detection_probability([[0.0, 0.0]], [[20.0, 0.0, 10.0]], (-0.2, 0.3), (1.05, 1.05), 10.0, n_theta=8192)
    assert got[0] == pytest.approx(expected, abs=1e-3)
    assert expected == pytest.approx(0.8317, abs=1e-3)


def test_k_counts_distinct_sensors():
    """Disjoint heading cones: P(k=1) = sum of alpha / pi, P(k=2) = 0, P(k=3) = 0 with two sensors.

    Nested disks (r = 5 inside r = 10, same centre): every leg entering the small one enters
    the large one, so P(k=2) = asin(5/20) / pi with long legs.
    """
    T, v = 10.0, (3.0, 4.0)                                 # legs >= 30 m > sqrt(D^2 - r^2)
    opposite = np.array([[20.0, 0.0, 10.0], [-25.0, 0.0, 5.0]])
    kw = dict(n_theta=8192)
    p1 = leg_detection_probability([[0.0, 0.0]], opposite, (-math.pi, math.pi), v, T, k=1, **kw)[0]
    assert p1 == pytest.approx((math.asin(0.5) + math.asin(0.2)) / math.pi, abs=1e-3)
    assert leg_detection_probability([[0.0, 0.0]], opposite, (-math.pi, math.pi), v, T, k=2, **kw)[0] == 0.0
    assert leg_detection_probability([[0.0, 0.0]], opposite, (-math.pi, math.pi), v, T, k=3, **kw)[0] == 0.0
    nested = np.array([[0.0, 20.0, 10.0], [0.0, 20.0, 5.0]])
    p2 = leg_detection_probability([[0.0, 0.0]], nested, (-math.pi, math.pi), v, T, k=2, **kw)[0]
    assert p2 == pytest.approx(math.asin(0.25) / math.pi, abs=1e-3)


# --------------------------------------------------------------------------- eqs. (7)-(17)
def _outside_cases(seed, n=50):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-30, 30, (n, 2))
    r = rng.uniform(0.5, 10.0, n)
    ang = rng.uniform(0, 2 * math.pi, n)
    d = r * rng.uniform(1.01, 6.0, n)
    p = c - d[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return c, r, p


def test_eq7_to_9_heading_cone_generators():
    """h, l are unit, 2 alpha apart, h at +alpha / l at -alpha from the bearing, and tangent to the disk."""
    c, r, p = _outside_cases(1)
    alpha = heading_cone_half_angle(c, r, p)
    d = np.hypot(*(c - p).T)
    np.testing.assert_allclose(np.sin(alpha), r / d, rtol=1e-12)            # eq. (7)
    h, l_ = heading_cone_vectors(c, r, p)
    np.testing.assert_allclose(np.linalg.norm(h, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(l_, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.arccos(np.clip((h * l_).sum(1), -1, 1)), 2 * alpha, atol=1e-7)
    u = (c - p) / d[:, None]
    cross = lambda a, b: a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]  # noqa: E731
    np.testing.assert_allclose(cross(u, h), np.sin(alpha), atol=1e-12)      # eq. (8): rotate by +alpha
    np.testing.assert_allclose(cross(u, l_), -np.sin(alpha), atol=1e-12)    # eq. (9): rotate by -alpha
    for g in (h, l_):                                                        # the generators are tangent lines
        np.testing.assert_allclose(np.abs(cross(g, c - p)), r, rtol=1e-9)
    np.testing.assert_allclose(psi(c, r, p), 2 * alpha, atol=1e-9)          # eq. (16): psi = 2 alpha


def test_eq11_heading_cone_is_the_set_of_rays_that_hit():
    c, r, p = _outside_cases(2, n=400)
    rng = np.random.default_rng(3)
    th = rng.uniform(-math.pi, math.pi, len(p))
    u = np.column_stack([np.cos(th), np.sin(th)])
    along = ((c - p) * u).sum(1)
    perp = (c - p)[:, 0] * u[:, 1] - (c - p)[:, 1] * u[:, 0]
    ray_hits = (along > 0) & (np.abs(perp) <= r)
    margin = np.abs(np.abs(perp) - r) > 1e-6
    np.testing.assert_array_equal(heading_in_cone(c, r, p, th)[margin], ray_hits[margin])
    assert ray_hits.any() and not ray_hits.all()


def test_eq15_velocity_bounds_put_the_target_on_the_circle():
    c, r, p = _outside_cases(4, n=200)
    rng = np.random.default_rng(5)
    alpha = heading_cone_half_angle(c, r, p)
    bearing = np.arctan2(*(c - p).T[::-1])
    th = bearing + rng.uniform(-0.999, 0.999, len(p)) * alpha                # inside the cone
    t = rng.uniform(1.0, 20.0, len(p))
    v_lo, v_hi = velocity_bounds(c, r, p, th, t)
    assert np.isfinite(v_lo).all() and np.isfinite(v_hi).all() and (v_lo > 0).all() and (v_hi >= v_lo).all()
    u = np.column_stack([np.cos(th), np.sin(th)])
    for v in (v_lo, v_hi):
        pos = p + (v * t)[:, None] * u
        np.testing.assert_allclose(np.hypot(*(pos - c).T), r, rtol=1e-9, atol=1e-9)
    # a speed strictly between the bounds puts the target inside at t, outside them outside
    mid = p + (0.5 * (v_lo + v_hi) * t)[:, None] * u
    assert (np.hypot(*(mid - c).T) < r).all()
    fast = p + (1.01 * v_hi * t + 1e-6)[:, None] * u
    assert (np.hypot(*(fast - c).T) > r).all()
    # outside the cone there is no such speed
    th_out = bearing + np.sign(rng.uniform(-1, 1, len(p))) * (alpha + 0.05)
    lo_out, hi_out = velocity_bounds(c, r, p, th_out, t)
    assert np.isnan(lo_out).all() and np.isnan(hi_out).all()


def test_eq12_to_17_velocity_cone():
    """xi, omega are unit vectors in the velocity plane of theta, zeta = eta - mu is their angle."""
    c, r, p = _outside_cases(6, n=100)
    rng = np.random.default_rng(7)
    alpha = heading_cone_half_angle(c, r, p)
    th = np.arctan2(*(c - p).T[::-1]) + rng.uniform(-0.99, 0.99, len(p)) * alpha
    t = rng.uniform(1.0, 20.0, len(p))
    v_lo, v_hi = velocity_bounds(c, r, p, th, t)
    eta, mu = velocity_cone_angles(v_lo, v_hi)
    np.testing.assert_allclose(np.tan(eta), 1 / v_lo, rtol=1e-9)            # eq. (14)
    np.testing.assert_allclose(np.tan(mu), 1 / v_hi, rtol=1e-9)
    xi, om = velocity_cone_vectors(th, eta, mu)
    np.testing.assert_allclose(np.linalg.norm(xi, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(om, axis=-1), 1.0, atol=1e-12)
    # in the vertical plane of heading theta: horizontal part along (cos, sin)
    for g in (xi, om):
        np.testing.assert_allclose(g[:, 0] * np.sin(th) - g[:, 1] * np.cos(th), 0.0, atol=1e-12)
    # a generator direction (cos th sin(pi/2 - a), sin th sin(pi/2 - a), cos(pi/2 - a)) moves 1/tan(a) = v per unit t
    np.testing.assert_allclose(np.hypot(xi[:, 0], xi[:, 1]) / xi[:, 2], v_lo, rtol=1e-9)
    angle = np.arccos(np.clip((xi * om).sum(-1), -1, 1))
    np.testing.assert_allclose(zeta(c, r, p, th, t), angle, atol=1e-7)      # eq. (17)
    np.testing.assert_allclose(zeta(c, r, p, th, t), eta - mu, atol=1e-12)


# --------------------------------------------------------------------------- P_S (eq. 19), Delta P_S (eq. 20)
def _network(seed, n=5, L=60.0):
    rng = np.random.default_rng(seed)
    sensors = np.column_stack([rng.uniform(0, L, (n, 2)), rng.choice([6.0, 10.0, 15.0], n)])
    pts, w = free_space_points(L, 5.0, [np.array([[20.0, 20.0], [30.0, 20.0], [30.0, 32.0], [20.0, 30.0]])])
    w = w * rng.uniform(0.5, 1.5, len(w))                                    # non-uniform f_p
    prior = TrackPrior(heading_rad=(-math.pi / 2, math.pi / 2), speed_mps=(0.3, 0.7),
                       durations_s=(8.0, 16.0, 25.0), duration_pmf=(0.5, 0.3, 0.2))
    return sensors, pts, w, prior


def test_free_space_points_avoid_obstacles_and_are_uniform():
    obs = [np.array([[20.0, 20.0], [40.0, 20.0], [40.0, 40.0], [20.0, 40.0]])]
    pts, w = free_space_points(100.0, 5.0, obs)
    assert len(pts) == 400 - 16
    assert not shapely.intersects_xy(shapely.Polygon(obs[0]), pts[:, 0], pts[:, 1]).any()
    np.testing.assert_allclose(w, 1.0 / len(pts))
    assert ((pts > 0) & (pts < 100)).all()


@pytest.mark.parametrize("k", [1, 2])
def test_eq19_is_the_pmf_and_fp_weighted_sum_of_leg_probabilities(k):
    sensors, pts, w, prior = _network(11)
    wn = w / w.sum()
    # the same heading rule on both sides (P_S uses the shared midpoint grid of N_THETA headings)
    expected = sum(pm * float(wn @ leg_detection_probability(pts, sensors, prior.heading_rad, prior.speed_mps, T, k=k,
                                                             n_theta=coverage.N_THETA))
                   for T, pm in zip(prior.durations_s, prior.duration_pmf, strict=True))
    assert detection_probability(sensors, pts, w, prior, k=k) == pytest.approx(expected, abs=1e-12)
    # and the default (edge-aware) rule agrees to within the midpoint rule's own error
    edges = sum(pm * float(wn @ leg_detection_probability(pts, sensors, prior.heading_rad, prior.speed_mps, T, k=k))
                for T, pm in zip(prior.durations_s, prior.duration_pmf, strict=True))
    assert edges == pytest.approx(expected, abs=2e-3)
    assert detection_probability(sensors, pts, 3.0 * w, prior, k=k) == pytest.approx(expected, abs=1e-12)


def test_eq19_matches_a_monte_carlo_of_whole_tracks():
    """Draw the leg duration from f_t, the maneuver point from f_p, then heading and speed."""
    sensors, pts, w, prior = _network(12)
    rng = np.random.default_rng(13)
    n = 60_000
    j = rng.choice(len(prior.durations_s), size=n, p=prior.duration_pmf)
    p_idx = rng.choice(len(pts), size=n, p=w / w.sum())
    hits = 0.0
    for jj, T in enumerate(prior.durations_s):
        sel = p_idx[j == jj]
        # one sample per drawn point: group the draws by point
        counts = np.bincount(sel, minlength=len(pts))
        m = int(counts.max())
        est = mc_leg_probability(pts, sensors, prior.heading_rad, prior.speed_mps, T, 1, rng, n=m)
        hits += float(counts @ est)
    mc = hits / n
    got = detection_probability(sensors, pts, w, prior, k=1)
    assert got == pytest.approx(mc, abs=MC_TOL)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("seed", [21, 22])
def test_eq20_gain_is_the_difference_of_two_detection_probabilities(k, seed):
    sensors, pts, w, prior = _network(seed)
    rng = np.random.default_rng(seed)
    g = np.arange(0.0, 61.0, 15.0)
    lattice = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    cand = np.vstack([lattice, rng.uniform(0, 60, (15, 2)), sensors[2, :2]])
    i = 2
    got = detection_gain(sensors, i, cand, pts, w, prior, k=k)
    base = detection_probability(sensors, pts, w, prior, k=k)
    expected = np.empty(len(cand))
    for c_idx, c in enumerate(cand):
        moved = sensors.copy()
        moved[i, :2] = c
        expected[c_idx] = detection_probability(moved, pts, w, prior, k=k) - base
    err = np.abs(got - expected)
    worst = int(np.argmax(err))
    assert err.max() <= 1e-9, f"k={k} candidate={cand[worst].tolist()} expected={expected[worst]!r} got={got[worst]!r}"
    assert got[-1] == pytest.approx(0.0, abs=1e-9)                          # not moving gains nothing


@pytest.mark.parametrize("k", [1, 2])
def test_eq20_gain_of_nearly_coincident_candidates(k):
    """Candidates 30-40 micrometres apart are different layouts: each gain is its own brute-force difference."""
    sensors, pts, w, prior = _network(21)
    c0 = np.array([31.23456, 28.7654])
    cand = np.array([c0, c0 + [3e-5, 0.0], c0 + [0.0, 4e-5]])
    got = detection_gain(sensors, 2, cand, pts, w, prior, k=k)
    base = detection_probability(sensors, pts, w, prior, k=k)
    expected = []
    for c in cand:
        moved = sensors.copy()
        moved[2, :2] = c
        expected.append(detection_probability(moved, pts, w, prior, k=k) - base)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9,
                               err_msg=f"k={k} sensors={sensors.tolist()} i=2 candidates={cand.tolist()}")


def test_probabilities_are_in_range_and_fall_with_k():
    sensors, pts, w, prior = _network(31, n=7)
    ps = [detection_probability(sensors, pts, w, prior, k=k) for k in (1, 2, 3)]
    assert 1.0 >= ps[0] >= ps[1] >= ps[2] >= 0.0
    assert ps[0] > 0 and ps[1] > 0


_sensor = st.tuples(st.floats(0, 60), st.floats(0, 60), st.sampled_from([5.0, 10.0, 20.0]))


@settings(max_examples=30, deadline=None)
@given(net=st.lists(_sensor, min_size=0, max_size=5), new=_sensor, k=st.integers(1, 3))
def test_adding_a_sensor_never_decreases_ps(net, new, k):
    pts = np.random.default_rng(0).uniform(0, 60, (40, 2))
    w = np.ones(len(pts))
    prior = TrackPrior(heading_rad=(-math.pi, math.pi), speed_mps=(0.3, 0.7), durations_s=(8.0, 25.0),
                       duration_pmf=(0.5, 0.5))
    before = np.array(net, dtype=float).reshape(-1, 3)
    after = np.vstack([before, np.array(new, dtype=float)])
    p0 = detection_probability(before, pts, w, prior, k=k)
    p1 = detection_probability(after, pts, w, prior, k=k)
    assert p1 >= p0 - 1e-12
    assert 0.0 <= p0 <= 1.0 and 0.0 <= p1 <= 1.0


def test_bad_inputs_raise_the_coverage_error():
    with pytest.raises(coverage.CoverageError):
        leg_detection_probability([[0.0, 0.0]], [[1.0, 1.0, 1.0]], (1.0, 0.0), (0.3, 0.7), 5.0)
    with pytest.raises(coverage.CoverageError):
        leg_detection_probability([[0.0, 0.0]], [[1.0, 1.0, 1.0]], (0.0, 1.0), (0.3, 0.7), 5.0, k=0)
    with pytest.raises(coverage.CoverageError):
        TrackPrior(heading_rad=(0.0, 1.0), speed_mps=(0.3, 0.7), durations_s=(8.0,), duration_pmf=(0.5,))


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("cell", [5.0, 2.5])
def test_eq20_gain_on_a_cell_lattice_is_the_difference_of_two_detection_probabilities(k, cell):
    """Candidates on a cell grid (the planner's case, tabulated per relative vector): cells of the
    f_p spacing (5 m, the lattice walk) and of half of it (2.5 m, the point walk), 64+ candidates."""
    sensors, pts, w, prior = _network(23)
    g = np.arange(cell / 2, 60.0, cell)
    cells = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    cand = cells[np.random.default_rng(5).choice(len(cells), 80, replace=False)]
    i = 1
    got = coverage.cell_gains(sensors, i, cand, np.ones(len(cand), dtype=bool), pts, w, prior, k=k, n_theta=32)
    base = detection_probability(sensors, pts, w, prior, k=k, n_theta=32)
    expected = np.empty(len(cand))
    for c_idx, c in enumerate(cand):
        moved = sensors.copy()
        moved[i, :2] = c
        expected[c_idx] = detection_probability(moved, pts, w, prior, k=k, n_theta=32) - base
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=f"k={k} cell={cell}")
    assert np.ptp(got) > 1e-3                                              # the candidates differ


def test_cell_gains_fills_the_cells_not_scored():
    sensors, pts, w, prior = _network(24)
    cells = np.array([[10.0, 10.0], [30.0, 30.0], [50.0, 12.0]])
    got = coverage.cell_gains(sensors, 0, cells, [0, 2], pts, w, prior, fill=-7.0)
    np.testing.assert_allclose(got[[0, 2]], detection_gain(sensors, 0, cells[[0, 2]], pts, w, prior), atol=1e-15)
    assert got[1] == -7.0


@pytest.mark.parametrize("seed", range(6))
def test_edge_rule_converges_to_the_fine_midpoint_rule(seed):
    """The default (edge-aware Gauss) rule against a 65,536-heading midpoint rule (error < 1e-4 there)."""
    pts, sensors, heading, speed, duration, k = random_case(seed)
    got = leg_detection_probability(pts, sensors, heading, speed, duration, k=k)
    fine = leg_detection_probability(pts, sensors, heading, speed, duration, k=k, n_theta=65536)
    coarse = leg_detection_probability(pts, sensors, heading, speed, duration, k=k, n_theta=coverage.N_THETA)
    assert np.abs(got - fine).max() <= 5e-4
    assert np.abs(got - fine).max() <= np.abs(coarse - fine).max() + 1e-6   # never worse than the midpoint rule


# --------------------------------------------------------------------------- the point walk of Delta P_S
def _walk_inputs(sensors, i, cand, pts_all, w_all, prior, n_theta):
    """What detection_gain hands the lattice kernels (k = 1): points within reach, B, the lattice."""
    sen = np.asarray(sensors, float)
    others = np.ascontiguousarray(np.delete(sen, i, axis=0))
    th = coverage._thetas(prior.heading_rad, n_theta)
    reach = prior.speed_mps[1] * max(prior.durations_s)
    R = float(sen[i, 2]) + reach
    sub = np.flatnonzero(kern.within(pts_all, np.ascontiguousarray(cand), R))
    pts, w = np.ascontiguousarray(pts_all[sub]), np.ascontiguousarray(w_all[sub] / w_all.sum())
    mix = coverage._Mix.of(prior)
    B = mix.table(coverage._order_stats(pts, others, th, reach, 1)[:, -1, :])
    lat = coverage._lattice(cand, pts, R, len(th))
    return float(sen[i, 2]), R, th, pts, w, B, lat, mix


@pytest.mark.parametrize("heading", [(-math.pi / 2, math.pi / 2), (-math.pi, math.pi)])
@pytest.mark.parametrize("cell,n_theta", [(5.0, 32), (2.5, 32), (1.0, 128), (5.0, 128), (5.0, 48), (2.5, 48)])
@pytest.mark.parametrize("seed", [41, 42])
def test_point_walk_equals_the_candidate_walks_to_rounding(seed, cell, n_theta, heading):
    """gain_scatter (each point adds its term to the candidates around it, early exits, zero
    weights skipped) against the per-candidate walks it replaces: gain_lattice (f_p on the cell
    lattice) and gain_local on the lattice (f_p coarser): the same sums to rounding."""
    rng = np.random.default_rng(seed)
    L = 60.0
    sensors = np.column_stack([rng.uniform(0, L, (7, 2)), rng.choice([6.0, 10.0, 20.0], 7)])
    sensors[3, :2] = sensors[2, :2] + [1.0, 0.5]                         # overlapping disks: saturated B
    pts_all, w_all = free_space_points(L, 5.0)
    w_all = w_all * rng.uniform(0.5, 1.5, len(w_all))
    w_all[rng.choice(len(w_all), 20, replace=False)] = 0.0               # zero-weight points (search memory)
    prior = TrackPrior(heading_rad=heading, speed_mps=(0.3, 0.7), durations_s=(8.0, 16.0, 25.0),
                       duration_pmf=(0.5, 0.3, 0.2))
    g = np.arange(cell / 2, L, cell)
    cells = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    cand = np.ascontiguousarray(cells[rng.permutation(len(cells))[: max(80, len(cells) // 2)]])
    r_i, R, th, pts, w, B, lat, mix = _walk_inputs(sensors, 1, cand, pts_all, w_all, prior, n_theta)
    assert lat is not None
    dense = cell == 5.0
    lo, step = coverage._grid_step(th)
    A = np.full_like(B, np.inf)
    if dense:
        ref = kern.gain_lattice(cand, pts, w, A, B, r_i, R, np.cos(th), np.sin(th), lo, step, True, *lat, *mix.args())
    else:
        ref = kern.gain_local(cand, pts, w, A, B, r_i, R, np.cos(th), np.sin(th), lo, step, True, True, *lat,
                              *mix.args())
    got = coverage._walk_gain(cand, pts, w, B, r_i, R, lat, prior, n_theta, dense)
    assert got is not None
    assert np.ptp(ref) > 1e-4                                            # the candidates differ
    # Two code paths summing the same terms in different orders, compiled by numba for the host
    # CPU (which may fuse multiply-adds): equal to a few ulps, not bit for bit (seen: 1-2 ulps on
    # an AMD EPYC). The gains are O(0.1); 1e-12 relative is ~4,500 ulps, far below any real error.
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)
    # a candidate given twice: the same operations in the same order, so exactly the same value twice
    twice = np.ascontiguousarray(np.vstack([cand, cand[:5]]))
    np.testing.assert_array_equal(coverage._walk_gain(twice, pts, w, B, r_i, R, lat, prior, n_theta, dense),
                                  np.append(got, got[:5]))


def test_k1_term_is_the_sum_it_stands_for():
    """The fixed-order heading sum against a plain one (the order changes the last bits only) and
    its early exit: with every term 0 it is the prefix sums' part alone."""
    rng = np.random.default_rng(7)
    H = 128
    for _ in range(300):
        M = rng.uniform(0, 0.3, (1, H))
        B = rng.uniform(0, 0.3, (1, H)) * (rng.uniform(size=(1, H)) < 0.7)
        cum = np.concatenate([[[0.0]], np.cumsum(M, axis=1)], axis=1)
        h0 = int(rng.integers(0, H - 1))
        h1 = int(rng.integers(h0 + 1, H + 1))
        b0 = int(rng.integers(h0, h1 + 1))
        b1 = int(rng.integers(b0, h1 + 1))
        got = kern._k1_term(cum, M, B, 0, 0, h0, h1, b0, b1, False)
        inside = np.zeros(H, bool)
        inside[b0:b1] = True
        plain = sum(max(M[0, h] - B[0, h], 0.0) if inside[h] else M[0, h] for h in range(h0, h1))
        assert got == pytest.approx(plain, rel=1e-13, abs=1e-15)
        if b1 > b0:
            Bz = B.copy()
            Bz[0, b0:b1] = 1.0                                            # every term of the loop is 0
            assert kern._k1_term(cum, M, Bz, 0, 0, h0, h1, b0, b1, False) == kern._k1_term(
                cum, M, B, 0, 0, h0, h1, b0, b1, True)


def test_walk_table_rows_and_their_maxima():
    """The memoised table: M as _pair_table gives it, prefix sums, and each row's maximum (the
    peak index only where the stored row is unimodal, so the windowed bound is exact there)."""
    prior = TrackPrior(heading_rad=(-math.pi, math.pi), speed_mps=(0.3, 0.7), durations_s=(8.0, 25.0),
                       duration_pmf=(0.5, 0.5))
    M, J0, J1, cum, peak, rowmax = coverage._walk_table(10.0, 9, 5.0, 2.5, 2.5, prior, 64)
    th = coverage._thetas(prior.heading_rad, 64)
    lo, step = coverage._grid_step(th)
    M2, J02, J12 = kern._pair_table(10.0, 9, 5.0, 2.5, 2.5, np.cos(th), np.sin(th), lo, step,
                                    *coverage._Mix.of(prior).args())
    np.testing.assert_allclose(M, M2, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(J0, J02)
    np.testing.assert_allclose(cum[:, 1:], np.cumsum(M, axis=1), rtol=1e-12, atol=1e-15)
    rows = np.flatnonzero(J1 > J0)
    assert len(rows) > 50 and (peak[rows] >= 0).mean() > 0.8
    for e in rows:
        assert rowmax[e] == M[e].max()
        if peak[e] >= 0:
            for b0, b1 in ((J0[e], J1[e]), (J0[e], peak[e] + 1), (peak[e], J1[e]), (J0[e] + 1, J1[e])):
                if b1 > b0:
                    assert kern._row_max(e, b0, b1, M, peak, rowmax) == M[e, b0:b1].max()
    assert coverage._walk_table(10.0, 9, 5.0, 2.5, 2.5, prior, 64)[0] is M   # memoised
    assert not M.flags.writeable


@pytest.mark.parametrize("cell", [5.0, 2.5])
def test_cell_gains_fall_back_to_the_candidate_walks_with_the_same_numbers(cell, monkeypatch):
    """A candidates' lattice map too large for the point walk: the per-candidate walks, the same
    values to rounding (the two walks sum in different orders)."""
    sensors, pts, w, prior = _network(25)
    g = np.arange(cell / 2, 60.0, cell)
    cells = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    walked = coverage.cell_gains(sensors, 1, cells, np.ones(len(cells), bool), pts, w, prior, n_theta=32)
    monkeypatch.setattr(coverage, "_WALK_MAP_SLACK", -(1 << 40))
    assert coverage._walk_gain(cells, pts, w, np.zeros((len(pts), 32)), 10.0, 27.5, (cell, 0.0, 0.0), prior, 32,
                               cell == 5.0) is None
    fallback = coverage.cell_gains(sensors, 1, cells, np.ones(len(cells), bool), pts, w, prior, n_theta=32)
    # different summation orders (point walk vs candidate walks): equal to rounding, not bit for bit
    np.testing.assert_allclose(walked, fallback, rtol=1e-12, atol=1e-15)
