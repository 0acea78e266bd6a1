"""Tests for sim.sensing: FOV disk, p_d, Gaussian noise, Poisson clutter (Sec. II)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from sim.sensing import observe, sample_disk_in_aoi

L = 100.0


def scans_many(n_scans, sensor_xy, r, targets_xy, p_d, sigma, lam, seed=0, active=None):
    """Repeat one geometry by stacking n_scans copies of the sensor (one vectorised call)."""
    rng = np.random.default_rng(seed)
    S = np.repeat(np.atleast_2d(sensor_xy), n_scans, axis=0)
    act = np.ones(len(targets_xy), bool) if active is None else active
    return observe(S, np.full(n_scans, r), targets_xy, act, p_d, sigma, lam, L, rng)


def test_detection_rate_matches_pd():
    targets = np.array([[55.0, 50.0], [50.0, 57.0], [44.0, 44.0]])  # all within r = 10
    scans = scans_many(4000, [50.0, 50.0], 10.0, targets, 0.7, 0.0, 0.0, seed=1)
    for j in range(3):
        k = sum(int(np.sum(s.truth_index == j)) for s in scans)
        assert stats.binomtest(k, 4000, 0.7).pvalue > 1e-3
    assert all(np.all(s.truth_index >= 0) for s in scans)


def test_fov_boundary_and_outside():
    r = 10.0
    targets = np.array([[60.0, 50.0], [60.0 + 1e-6, 50.0], [50.0, 40.1], [50.0, 39.9], [90.0, 90.0]])
    scans = scans_many(200, [50.0, 50.0], r, targets, 1.0, 0.0, 0.0, seed=2)
    for s in scans:
        assert sorted(s.truth_index.tolist()) == [0, 2]  # closed disk: |d| = r is inside
        # noise-free: measurements equal truth
        assert np.array_equal(s.z, targets[s.truth_index])


def test_inactive_targets_never_detected():
    targets = np.array([[51.0, 50.0], [49.0, 50.0]])
    scans = scans_many(300, [50.0, 50.0], 5.0, targets, 1.0, 1.0, 0.0, seed=3, active=np.array([True, False]))
    assert all(s.truth_index.tolist() == [0] for s in scans)


def test_fov_matches_brute_force():
    rng = np.random.default_rng(4)
    S = rng.uniform(0, L, (40, 2))
    r = rng.uniform(5, 30, 40)
    T = rng.uniform(0, L, (25, 2))
    scans = observe(S, r, T, np.ones(25, bool), 1.0, 0.0, 0.0, L, rng)
    for i, s in enumerate(scans):
        brute = [j for j in range(25) if math.hypot(*(T[j] - S[i])) <= r[i]]
        assert s.sensor_index == i
        assert sorted(s.truth_index.tolist()) == brute


def test_noise_covariance():
    sigma = 2.0
    targets = np.array([[50.0, 50.0]])
    scans = scans_many(20000, [50.0, 50.0], 30.0, targets, 1.0, sigma, 0.0, seed=5)
    err = np.concatenate([s.z for s in scans]) - targets[0]
    n = err.shape[0]
    assert n == 20000
    assert np.all(np.abs(err.mean(axis=0)) < 5 * sigma / math.sqrt(n))
    cov = np.cov(err.T)
    se_var = sigma**2 * math.sqrt(2.0 / (n - 1))
    assert abs(cov[0, 0] - sigma**2) < 5 * se_var and abs(cov[1, 1] - sigma**2) < 5 * se_var
    assert abs(cov[0, 1]) < 5 * sigma**2 / math.sqrt(n)
    assert stats.normaltest(err[:, 0]).pvalue > 1e-3


def test_per_sensor_parameters_broadcast():
    rng = np.random.default_rng(6)
    S = np.array([[50.0, 50.0], [50.0, 50.0]])
    T = np.array([[51.0, 50.0]])
    scans = observe(np.repeat(S, 1000, 0), 5.0, T, [True], np.tile([1.0, 0.0], 1000), np.tile([0.0, 1.0], 1000), 0.0,
                    L, rng)
    assert all(len(s.z) == 1 and np.array_equal(s.z[0], T[0]) for s in scans[0::2])
    assert all(len(s.z) == 0 for s in scans[1::2])


def test_clutter_count_poisson_and_location():
    lam = 3.5
    r = 12.0
    corner = np.array([4.0, 3.0])  # disk sticks out of the AOI on two sides
    scans = scans_many(6000, corner, r, np.empty((0, 2)), 0.9, 1.0, lam, seed=7)
    counts = np.array([len(s.z) for s in scans])
    n = counts.size
    assert abs(counts.mean() - lam) < 5 * math.sqrt(lam / n)
    assert abs(counts.var(ddof=1) - lam) < 5 * lam * math.sqrt(2.0 / n + 1.0 / (lam * n))
    z = np.concatenate([s.z for s in scans])
    assert np.all(np.hypot(*(z - corner).T) <= r + 1e-9)
    assert np.all((z >= 0.0) & (z <= L))
    assert all(np.all(s.truth_index == -1) for s in scans)
    # uniform on D ∩ AOI: the quadrant x >= 4, y >= 3 holds a quarter of the disk,
    # i.e. (pi r^2 / 4) / area(D ∩ AOI) of the points (area by fine grid)
    g = np.linspace(0, 20, 2001)
    gx, gy = np.meshgrid(g, g)
    cell = (g[1] - g[0]) ** 2
    area = np.sum(np.hypot(gx - 4.0, gy - 3.0) <= r) * cell
    frac = np.mean((z[:, 0] >= 4.0) & (z[:, 1] >= 3.0))
    assert frac == pytest.approx(math.pi * r * r / 4.0 / area, abs=0.02)


def test_clutter_uniform_in_disk():
    r = 10.0
    rng = np.random.default_rng(8)
    c = np.full((5000, 2), 50.0)
    z, kept = sample_disk_in_aoi(c, np.full(5000, r), L, rng)
    assert kept.tolist() == list(range(5000))
    rho2 = np.sum((z - 50.0) ** 2, axis=1) / r**2  # uniform on a disk <=> (rho/r)^2 ~ U(0,1)
    assert stats.kstest(rho2, "uniform").pvalue > 1e-3
    ang = np.arctan2(z[:, 1] - 50.0, z[:, 0] - 50.0)
    assert stats.kstest((ang + np.pi) / (2 * np.pi), "uniform").pvalue > 1e-3


def test_disk_outside_aoi_gets_no_clutter():
    z, kept = sample_disk_in_aoi(np.array([[-20.0, 50.0], [50.0, 50.0]]), np.array([5.0, 5.0]), L,
                                 np.random.default_rng(0))
    assert kept.tolist() == [1]


def test_truth_order_shuffled_and_deterministic():
    T = np.array([[50.0 + 0.1 * j, 50.0] for j in range(5)])
    scans = scans_many(3000, [50.0, 50.0], 10.0, T, 1.0, 0.1, 1.0, seed=9)
    first = np.array([s.truth_index[0] for s in scans if len(s.truth_index)])
    freq = np.array([np.sum(first == j) for j in [-1, 0, 1, 2, 3, 4]])
    assert np.all(freq[1:] > 0.1 * first.size)  # no target always comes first
    again = scans_many(3000, [50.0, 50.0], 10.0, T, 1.0, 0.1, 1.0, seed=9)
    assert all(np.array_equal(a.z, b.z) and np.array_equal(a.truth_index, b.truth_index)
               for a, b in zip(scans, again, strict=True))


def test_sensor_ids_and_empty_inputs():
    rng = np.random.default_rng(0)
    scans = observe(np.array([[1.0, 1.0], [2.0, 2.0]]), [1.0, 1.0], np.empty((0, 2)), np.empty(0, bool), 1.0, 0.0, 0.0,
                    L, rng, sensor_ids=[7, 3])
    assert [s.sensor_index for s in scans] == [7, 3]
    assert all(s.z.shape == (0, 2) and s.truth_index.shape == (0,) for s in scans)
    assert observe(np.empty((0, 2)), [], np.array([[1.0, 1.0]]), [True], 1.0, 0.0, 0.0, L, rng) == []
