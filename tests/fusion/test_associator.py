"""Gating and GNN association against scipy, direct linear algebra, Monte Carlo and brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.associator import GNNAssociator, chi2_gate, gate_costs, gnn_assign
from fusion.base import FusionConfigError


@pytest.mark.parametrize("p", [0.9, 0.99, 0.999, 0.9999])
def test_chi2_gate_matches_scipy(p):
    assert chi2_gate(p, 2) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)
    assert chi2_gate(p, 3) == pytest.approx(chi2.ppf(p, 3), rel=1e-12)


def test_chi2_gate_rejects_bad_probability():
    for p in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(FusionConfigError):
            chi2_gate(p)


def test_gate_holds_its_probability_monte_carlo():
    """A fraction P_G of innovations drawn from N(0, S) fall inside the gate."""
    rng = np.random.default_rng(11)
    P_pos = np.array([[[3.0, 1.2], [1.2, 2.0]]])
    sigma = 0.7
    S = P_pos[0] + sigma**2 * np.eye(2)
    n = 40_000
    z = rng.multivariate_normal([5.0, -2.0], S, n)
    d2, _ = gate_costs(np.array([[5.0, -2.0]]), P_pos, z, np.full(n, sigma))
    for p in (0.9, 0.99):
        frac = np.mean(d2[:, 0] <= chi2_gate(p))
        assert abs(frac - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_gate_costs_match_direct_linear_algebra():
    rng = np.random.default_rng(12)
    m, n = 5, 7
    x_pos = rng.uniform(-10, 10, (m, 2))
    A = rng.standard_normal((m, 2, 2))
    P_pos = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(2)
    z = rng.uniform(-10, 10, (n, 2))
    sigma = rng.uniform(0.1, 2.0, n)
    d2, logdet = gate_costs(x_pos, P_pos, z, sigma)
    for i in range(n):
        for j in range(m):
            S = P_pos[j] + sigma[i] ** 2 * np.eye(2)
            y = z[i] - x_pos[j]
            assert d2[i, j] == pytest.approx(y @ np.linalg.inv(S) @ y, rel=1e-10)
            assert logdet[i, j] == pytest.approx(np.linalg.slogdet(2 * np.pi * S)[1], rel=1e-10, abs=1e-12)


def _brute_force(cost, miss):
    """Minimum of sum(pair costs) + sum(miss costs) over all partial one-to-one maps rows -> cols."""
    n, m = cost.shape
    best = math.inf
    for choice in itertools.product(range(-1, m), repeat=n):
        used = [c for c in choice if c >= 0]
        if len(used) != len(set(used)):
            continue
        total = sum(miss[i] if c < 0 else cost[i, c] for i, c in enumerate(choice))
        best = min(best, total)
    return best


def test_gnn_assign_matches_brute_force():
    rng = np.random.default_rng(13)
    for _ in range(300):
        n, m = int(rng.integers(1, 5)), int(rng.integers(0, 5))
        cost = rng.uniform(-2.0, 10.0, (n, m))
        cost[rng.random((n, m)) < 0.35] = np.inf
        miss = rng.uniform(0.0, 8.0, n)
        pairs, unassigned = gnn_assign(cost, miss)
        rows = [i for i, _ in pairs]
        cols = [j for _, j in pairs]
        assert sorted(rows + unassigned) == list(range(n))
        assert len(set(cols)) == len(cols)
        assert all(np.isfinite(cost[i, j]) for i, j in pairs)
        total = sum(cost[i, j] for i, j in pairs) + sum(miss[i] for i in unassigned)
        assert total == pytest.approx(_brute_force(cost, miss), abs=1e-9)


def test_gnn_beats_greedy_nearest_neighbour():
    # greedy takes (0, 0) = 1 then (1, 1) = 9: total 10; the optimum is (0, 1) + (1, 0) = 2 + 3
    cost = np.array([[1.0, 2.0], [3.0, 9.0]])
    pairs, unassigned = gnn_assign(cost, np.array([100.0, 100.0]))
    assert pairs == [(0, 1), (1, 0)] and unassigned == []


def _track_along(direction, center, major_std=5.0, minor_std=0.5):
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    v = np.array([-u[1], u[0]])
    P = np.eye(4)
    P[:2, :2] = major_std**2 * np.outer(u, u) + minor_std**2 * np.outer(v, v)
    x = np.array([center[0], center[1], *(2.0 * u)])
    return x, P, u


def test_crossing_targets_use_mahalanobis_not_euclid(make_measurement):
    """Two tracks crossing diagonally at the origin, each uncertain along its own heading.

    Each detection lies 3 m behind its own track along the track's heading, which is
    Euclidean-closer to the *other* track, but 6 sigma off that track's minor axis.
    """
    xa, Pa, ua = _track_along((1, 1), (0.0, 0.3))
    xb, Pb, ub = _track_along((1, -1), (0.0, -0.3))
    det_a = xa[:2] - 3 * ua
    det_b = xb[:2] - 3 * ub
    assert np.linalg.norm(det_a - xb[:2]) < np.linalg.norm(det_a - xa[:2])  # Euclid would swap
    ms = [make_measurement(*det_b, sigma_m=0.1, detection_id=0),
          make_measurement(*det_a, sigma_m=0.1, detection_id=1)]
    res = GNNAssociator(0.999).associate(np.array([xa, xb]), np.array([Pa, Pb]), ms)
    assert set(res.pairs) == {(0, 1), (1, 0)}
    assert res.unassigned_detections == () and res.unassigned_tracks == ()


def test_one_track_takes_one_detection_per_scan(make_measurement):
    x = np.array([[0.0, 0.0, 0.0, 0.0]])
    P = np.diag([4.0, 4.0, 1.0, 1.0])[None]
    ms = [make_measurement(0.5, 0.0, detection_id=0), make_measurement(-0.2, 0.1, detection_id=1)]
    res = GNNAssociator(0.999).associate(x, P, ms)
    assert res.pairs == ((0, 1),)           # the closer one
    assert res.unassigned_detections == (0,)
    assert res.unassigned_tracks == ()


def test_gate_excludes_far_detection(make_measurement):
    x = np.array([[0.0, 0.0, 0.0, 0.0], [100.0, 0.0, 0.0, 0.0]])
    P = np.broadcast_to(np.diag([1.0, 1.0, 1.0, 1.0]), (2, 4, 4)).copy()
    ms = [make_measurement(10.0, 0.0)]  # d2 = 100 / 2 = 50 > 13.8 for track 0
    res = GNNAssociator(0.999).associate(x, P, ms)
    assert res.pairs == () and res.unassigned_detections == (0,) and res.unassigned_tracks == (0, 1)


def test_finite_miss_cost_leaves_unlikely_pair_unassigned(make_measurement):
    x = np.zeros((1, 4))
    P = np.diag([1.0, 1.0, 1.0, 1.0])[None]
    m = make_measurement(3.0, 0.0)              # S = 2 I: d2 = 4.5 (inside the 0.999 gate)
    nll = 0.5 * 4.5 + 0.5 * math.log(np.linalg.det(2 * np.pi * 2 * np.eye(2)))
    assert GNNAssociator(0.999, miss_cost_nll=nll - 0.01).associate(x, P, [m]).pairs == ()
    assert GNNAssociator(0.999, miss_cost_nll=nll + 0.01).associate(x, P, [m]).pairs == ((0, 0),)
    assert GNNAssociator(0.999).associate(x, P, [m]).pairs == ((0, 0),)  # gate-boundary rule


def test_association_is_equivariant_under_permutation(make_measurement):
    """Permuting the detections permutes the result (no hidden dependence on input order)."""
    rng = np.random.default_rng(14)
    X = np.column_stack([rng.uniform(0, 50, (6, 2)), np.zeros((6, 2))])
    P = np.broadcast_to(np.diag([2.0, 2.0, 1.0, 1.0]), (6, 4, 4)).copy()
    dets = [make_measurement(*(X[j, :2] + rng.normal(0, 1, 2)), detection_id=j) for j in range(6)]
    dets += [make_measurement(*rng.uniform(0, 50, 2), detection_id=6 + c) for c in range(4)]
    a = GNNAssociator(0.999)
    ref = {dets[i].detection_id: j for j, i in a.associate(X, P, dets).pairs}
    for _ in range(5):
        perm = rng.permutation(len(dets))
        shuffled = [dets[i] for i in perm]
        got = {shuffled[i].detection_id: j for j, i in a.associate(X, P, shuffled).pairs}
        assert got == ref
    assert all(ref.get(j) == j for j in range(6))


def test_empty_inputs(make_measurement):
    a = GNNAssociator()
    res = a.associate(np.zeros((0, 4)), np.zeros((0, 4, 4)), [make_measurement(0.0, 0.0)])
    assert res.unassigned_detections == (0,) and res.pairs == ()
    res = a.associate(np.zeros((2, 4)), np.broadcast_to(np.eye(4), (2, 4, 4)), [])
    assert res.unassigned_tracks == (0, 1)
    with pytest.raises(FusionConfigError):
        GNNAssociator(miss_cost_nll=math.inf)
