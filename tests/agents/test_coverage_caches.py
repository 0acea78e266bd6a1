"""The shortcuts of Delta P_S (eq. 20) give the numbers of the computations they stand for, bit for bit.

* ``kth_near`` with many sensors looks them up by a grid: against the definition (every
  sensor within reach, every heading, the k smallest) and against the merge of runs on
  small groups of sensors (which take the plain loop);
* ``_within`` (the candidates' memoised reach mask and the own position's test) against
  ``coverage_kernels.within`` of all the centres, the own position anywhere, also below
  the candidates and at distance R;
* the own position's ``gain_local`` on the points of its bucket window against the call
  on every point;
* the memoised lattice and candidate map against fresh computations, and ``cell_gains``
  with warm caches against cold ones.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import coverage
from agents import coverage_kernels as kern

PRIOR = coverage.TrackPrior(heading_rad=(-math.pi / 2, math.pi / 2), speed_mps=(0.3, 0.7),
                            durations_s=(8.0, 16.0, 25.0), duration_pmf=(0.5, 0.3, 0.2))


def _grid(L: float, h: float) -> np.ndarray:
    g = np.arange(h / 2, L, h)
    return np.column_stack([a.ravel() for a in np.meshgrid(g, g)])


def _sensors(rng: np.random.Generator, n: int, L: float) -> np.ndarray:
    xy = rng.uniform(0, L, (n, 2))
    xy[: n // 5] = np.round(xy[: n // 5] / 5.0) * 5.0 + 2.5   # some on the f_p lattice
    if n > 3:
        xy[3] = xy[2]                                          # two in one place
    return np.column_stack([xy, rng.choice([5.0, 10.0, 20.0], n)])


def ref_kth_near(pts, sen, th, reach, k):
    """The definition: the k smallest s_i(theta) over the sensors within reach (0 inside a disk)."""
    out = np.full((len(pts), k, len(th)), np.inf)
    c, s = np.cos(th), np.sin(th)
    for p, (px, py) in enumerate(pts):
        for h in range(len(th)):
            vals = []
            for sx, sy, r in sen:
                rx, ry = sx - px, sy - py
                d = math.sqrt(rx * rx + ry * ry)
                if d - r > reach:
                    continue
                vals.append(0.0 if d <= r else kern._near(rx, ry, r, c[h], s[h]))
            vals = sorted(vals)[:k]
            out[p, : len(vals), h] = vals
    return out


@pytest.mark.parametrize(("n", "k", "H"), [(30, 1, 32), (40, 2, 32), (25, 1, 128), (60, 3, 16)])
def test_kth_near_with_the_sensor_grid_is_the_definition(n, k, H):
    rng = np.random.default_rng([n, k, H])
    L = 200.0
    sen = _sensors(rng, n, L)
    pts = np.vstack([rng.uniform(-20, L + 20, (30, 2)), sen[:5, :2], _grid(L, 40.0)])
    th = coverage._thetas(PRIOR.heading_rad, H)
    lo, step = coverage._grid_step(th)
    reach = 17.5
    got = kern.kth_near(pts, sen, np.cos(th), np.sin(th), reach, k, lo, step)
    assert n >= kern._GRID_MIN_SENSORS
    np.testing.assert_array_equal(got, ref_kth_near(pts, sen, th, reach, k))
    # the plain loop on groups of fewer sensors, merged: the k smallest of the union
    parts = [kern.kth_near(pts, sen[j:j + 10], np.cos(th), np.sin(th), reach, k, lo, step)
             for j in range(0, n, 10)]
    merged = np.sort(np.concatenate(parts, axis=1), axis=1)[:, :k, :]
    np.testing.assert_array_equal(got, merged)


def test_within_of_candidates_and_own_position_is_the_kernels_mask():
    rng = np.random.default_rng(4)
    pts = _grid(300.0, 5.0)
    cells = _grid(300.0, 5.0)
    keep = rng.random(len(cells)) < 0.7
    cand = np.ascontiguousarray(cells[keep & (cells[:, 0] > 20) & (cells[:, 1] > 30)])
    ckey = coverage._cand_key(cand)
    R = 27.5
    owns = np.vstack([rng.uniform(-10, 310, (40, 2)),
                      [[cand[:, 0].min(), cand[:, 1].min()], [cand[:, 0].min() - 1e-9, 100.0],
                       [100.0, cand[:, 1].min() - 3.0], [2.5 + R, 52.5], [150.0 + R, 150.0]]])
    for own in owns:
        centres = np.ascontiguousarray(np.vstack([cand, own]))
        np.testing.assert_array_equal(coverage._within(pts, centres, R, ckey), kern.within(pts, centres, R))


@pytest.mark.parametrize("k", [1, 2])
def test_own_position_on_its_bucket_window_is_the_whole_call(k):
    rng = np.random.default_rng([k, 8])
    pts = _grid(200.0, 5.0)[rng.random(1600) < 0.8]
    w = rng.random(len(pts))
    w[rng.random(len(pts)) < 0.2] = 0.0
    sen = _sensors(rng, 12, 200.0)
    th = coverage._thetas(PRIOR.heading_rad, 32)
    lo, step = coverage._grid_step(th)
    mix = coverage._Mix.of(PRIOR)
    s_o = coverage._order_stats(pts, sen, th, 17.5, k)
    B = mix.table(s_o[:, -1, :])
    A = mix.table(s_o[:, -2, :]) if k > 1 else B
    R = 10.0 + 17.5
    for own in np.vstack([rng.uniform(0, 200, (25, 2)), pts[:3], [[0.0, 0.0], [200.0, 200.0]]]):
        c = np.ascontiguousarray(own[None, :])
        full = kern.gain_local(c, pts, w, A, B, 10.0, R, np.cos(th), np.sin(th), lo, step, k == 1, False, 1.0, 0.0,
                               0.0, *mix.args())
        near = coverage._bucket_window(pts, own, R)
        assert len(near) < len(pts)
        An = np.ascontiguousarray(A[near])
        sub = kern.gain_local(c, np.ascontiguousarray(pts[near]), np.ascontiguousarray(w[near]), An,
                              np.ascontiguousarray(B[near]), 10.0, R, np.cos(th), np.sin(th), lo, step, k == 1,
                              False, 1.0, 0.0, 0.0, *mix.args())
        np.testing.assert_array_equal(full, sub)


def ref_lattice(cand, pts, R, H):
    """coverage._lattice before its candidates' part was memoised."""
    if len(cand) < 64 or len(pts) == 0:
        return None
    steps = np.concatenate([np.diff(np.unique(cand[:, 0])), np.diff(np.unique(cand[:, 1]))])
    steps = steps[steps > coverage._LATTICE_TOL]
    if not len(steps):
        return None
    g = float(steps.min())
    n = int(math.ceil(R / g)) + 2
    if (2 * n + 1) ** 2 * H > coverage._LATTICE_MAX_TABLE:
        return None
    for col in (cand[:, 0], cand[:, 1], pts[:, 0], pts[:, 1]):
        q = (col - col[0]) / g
        if np.abs(q - np.round(q)).max() * g > coverage._LATTICE_TOL:
            return None
    off = cand[0] - pts[0]
    off = off - np.round(off / g) * g
    return g, float(off[0]), float(off[1])


def test_memoised_lattice_is_the_lattice():
    rng = np.random.default_rng(2)
    cells = _grid(100.0, 5.0)
    cases = [(cells, _grid(100.0, 5.0)), (cells, _grid(100.0, 10.0)), (cells + 1.0, _grid(100.0, 5.0)),
             (cells[:50], _grid(100.0, 5.0)), (cells + rng.normal(0, 1e-6, cells.shape), _grid(100.0, 5.0)),
             (cells, _grid(100.0, 5.0) + rng.normal(0, 1e-6, (400, 2))), (_grid(100.0, 0.01)[:5000], cells)]
    for cand, pts in cases:
        for R in (27.5, 37.5, 1e4):
            for H in (32, 128):
                assert coverage._lattice(cand, pts, R, H) == ref_lattice(cand, pts, R, H)


def test_cell_gains_with_warm_caches_equal_cold_ones():
    rng = np.random.default_rng(6)
    cells = _grid(150.0, 5.0)
    pts, w = cells.copy(), rng.random(len(cells))
    cand = rng.random(len(cells)) < 0.9
    sen = _sensors(rng, 30, 150.0)
    for _ in range(2):
        for f in (coverage._cand_step, coverage._cand_map, coverage._cand_within):
            f.cache_clear()
        cold = [coverage.cell_gains(sen, i, cells, cand, pts, w, PRIOR, n_theta=32) for i in range(0, 30, 7)]
        warm = [coverage.cell_gains(sen, i, cells, cand, pts, w, PRIOR, n_theta=32) for i in range(0, 30, 7)]
        for a, b in zip(cold, warm, strict=True):
            np.testing.assert_array_equal(a, b)
        sen[:, :2] += rng.normal(0, 3.0, (30, 2))
    assert coverage._cand_within.cache_info().hits > 0 and coverage._cand_map.cache_info().hits > 0


@pytest.mark.parametrize(("k", "n_theta"), [(1, 128), (2, 32), (1, 1)])
def test_incremental_detection_probability_is_detection_probability(k, n_theta):
    """A sequence like an optimiser's (a base layout, one-coordinate probes around it, steps that move
    every sensor, repeats, a sensor count change): the same float as detection_probability each time."""
    rng = np.random.default_rng([k, n_theta])
    pts, w = coverage.free_space_points(100.0, 5.0, [np.array([[40.0, 40.0], [60.0, 40.0], [50.0, 60.0]])])
    w = w * rng.uniform(0.5, 1.5, len(w))
    heading = PRIOR.heading_rad if n_theta > 1 else (0.3, 0.3)
    prior = coverage.TrackPrior(heading_rad=heading, speed_mps=PRIOR.speed_mps, durations_s=PRIOR.durations_s,
                                duration_pmf=PRIOR.duration_pmf)
    ps = coverage.DetectionProbability(pts, w, prior, k=k, n_theta=n_theta, memory=3)
    base = np.column_stack([rng.uniform(0, 100, (8, 2)), rng.choice([5.0, 10.0], 8)])
    for step in range(60):
        kind = step % 6
        if kind == 0:
            base = base.copy()
            base[:, :2] = np.clip(base[:, :2] + rng.normal(0, 8.0, (8, 2)), 0, 100)   # every sensor moves
            sen = base
        elif kind in (1, 2, 3):
            sen = base.copy()
            sen[rng.integers(8), rng.integers(2)] += 0.5                             # a probe
        elif kind == 4:
            sen = base.copy()                                                        # the base again
        else:
            sen = base[: 7 if step % 12 else 8].copy()                               # another count
        want = coverage.detection_probability(sen, pts, w, prior, k=k, n_theta=n_theta)
        assert ps(sen) == want
    assert coverage.DetectionProbability(pts, w, prior)(np.empty((0, 3))) == 0.0
