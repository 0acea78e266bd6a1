"""Tests for agents.decomposition: cells, C-obstacles, G (Defs 6-8, eq. 5), C-targets (Def 10,
Prop 1) and P_R (eq. 21), each against an independent computation."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon

from agents.decomposition import Decomposition, c_target, connected_labels, observation_labels, polyline_length_m
from agents.planner import pursuit_channel

RECT = np.array([[-1.0, -0.6], [1.0, -0.6], [1.0, 0.6], [-1.0, 0.6]])  # UGV body, R = hypot(1, .6)
OBSTACLES = [
    np.array([[20.0, 20.0], [40.0, 20.0], [40.0, 30.0], [20.0, 30.0]]),
    np.array([[60.0, 50.0], [80.0, 50.0], [70.0, 80.0]]),
]


@pytest.fixture(scope="module")
def ugv() -> Decomposition:
    return Decomposition(100.0, 5.0, OBSTACLES, RECT, 10.0)


def test_grid_row_major_and_actual_cell_size():
    d = Decomposition(100.0, 5.0, [], None, 10.0)
    assert (d.n_side, d.n_cells, d.cell_m) == (20, 400, 5.0)
    # row-major from the south-west corner: k = row * n + col
    assert np.allclose(d.centroids[0], [2.5, 2.5])
    assert np.allclose(d.centroids[1], [7.5, 2.5])
    assert np.allclose(d.centroids[20], [2.5, 7.5])
    assert np.allclose(d.centroids[399], [97.5, 97.5])
    assert np.allclose(shapely.area(d.boxes), 25.0)
    d2 = Decomposition(10.0, 3.0, [], None, 1.0)  # ceil(10/3) = 4 cells of 2.5 m
    assert d2.n_side == 4 and d2.cell_m == pytest.approx(2.5)


def test_uav_has_no_c_obstacles():
    d = Decomposition(100.0, 5.0, OBSTACLES, None, 20.0)
    assert d.free.all() and d.c_obstacles == []
    n = d.n_side
    assert len(d.arcs) == 2 * n * (n - 1)
    assert d.graph.number_of_nodes() == d.n_cells
    assert np.allclose(d.arc_d_m, 5.0)


def test_free_cells_match_distance_to_obstacles(ugv):
    """free <=> the cell square keeps a clearance of R from every obstacle (up to the
    polygonal approximation of the disk) and the centroid is R inside the AOI."""
    r = ugv.radius_m
    assert r == pytest.approx(math.hypot(1.0, 0.6))
    obs = [Polygon(o) for o in OBSTACLES]
    clearance = np.array([min(b.distance(o) for o in obs) for b in ugv.boxes])
    cx, cy = ugv.centroids.T
    inside = (np.minimum.reduce([cx, cy, 100 - cx, 100 - cy]) >= r)
    surely_free = (clearance > r * 1.01) & inside
    surely_blocked = (clearance <= r) | ~inside
    assert np.all(ugv.free[surely_free])
    assert not np.any(ugv.free[surely_blocked])
    assert surely_blocked.sum() > 40 and surely_free.sum() > 250


def test_free_cells_are_collision_free_for_every_orientation():
    """Brute force: the rotated platform placed anywhere in a free cell misses the obstacles."""
    rng = np.random.default_rng(3)
    fine = Decomposition(100.0, 1.3, OBSTACLES, RECT, 10.0)  # cells not aligned with the obstacles
    obs = shapely.union_all([Polygon(o) for o in OBSTACLES])
    body = Polygon(RECT)
    # the free cells nearest to the obstacles are the critical ones
    near = np.flatnonzero(fine.free & (shapely.distance(fine.boxes, obs) < fine.radius_m + 0.5))
    assert near.size > 20
    c = fine.cell_m
    for k in near:
        x0, y0 = fine.centroids[k] - c / 2
        for _ in range(20):
            px, py = x0 + c * rng.random(), y0 + c * rng.random()
            th = rng.uniform(-np.pi, np.pi)
            placed = affinity.translate(affinity.rotate(body, th, origin=(0, 0), use_radians=True), px, py)
            assert not placed.intersects(obs)


def test_arcs_are_exactly_the_shared_edges(ugv):
    """Def 8 by brute force: two free cells are adjacent iff their squares share an edge."""
    free = np.flatnonzero(ugv.free)
    expected = set()
    for a_i, a in enumerate(free):
        for b in free[a_i + 1:]:
            if abs(ugv.rows[a] - ugv.rows[b]) + abs(ugv.cols[a] - ugv.cols[b]) > 1:
                continue
            if ugv.boxes[a].intersection(ugv.boxes[b]).length > 0:
                expected.add((int(a), int(b)))
    got = {(int(a), int(b)) for a, b in ugv.arcs}
    assert got == expected
    g = ugv.graph
    assert set(g.nodes) == set(free.tolist())
    assert {tuple(sorted(e)) for e in g.edges} == expected


def test_eq5_arc_length_is_max_platform_displacement(ugv):
    """eq. (5): max over the platform's points of the displacement, orientation fixed."""
    rng = np.random.default_rng(0)
    for (a, b), d in zip(ugv.arcs[:50], ugv.arc_d_m[:50], strict=False):
        th = rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        body = RECT @ rot.T
        disp = (body + ugv.centroids[b]) - (body + ugv.centroids[a])
        assert d == pytest.approx(np.max(np.hypot(*disp.T)))
    assert np.allclose(ugv.arc_d_m, 5.0)


def test_cell_of(ugv):
    assert ugv.free[0] and ugv.cell_of((2.0, 3.0)) == 0
    assert ugv.cell_of((-0.1, 50.0)) == -1
    assert ugv.cell_of((50.0, 100.1)) == -1
    assert ugv.cell_of((np.nan, 1.0)) == -1
    assert ugv.cell_of((52.0, 97.0)) == 19 * 20 + 10
    # a point inside an obstacle snaps to the nearest free centroid (brute force)
    p = np.array([30.0, 24.0])
    k = ugv.cell_of(p)
    free = np.flatnonzero(ugv.free)
    assert ugv.free[k]
    assert np.hypot(*(ugv.centroids[k] - p)) == pytest.approx(np.min(np.hypot(*(ugv.centroids[free] - p).T)))
    # corner points (x = L) belong to the last column / row, or snap
    many = ugv.cells_of(np.array([[100.0, 100.0], [0.0, 0.0], [50.0, -1.0]]))
    assert many[2] == -1 and ugv.free[many[0]] and ugv.free[many[1]]


def test_path_to_waypoints_removes_collinear_and_replaces_start():
    d = Decomposition(50.0, 5.0, [], None, 5.0)
    path = [0, 1, 2, 3, 13, 23, 24]  # east x3, north x2, east x1
    wps = d.path_to_waypoints(path)
    assert np.allclose(wps, d.centroids[[0, 3, 23, 24]])
    wps = d.path_to_waypoints(path, start_xy=(1.0, 1.0), end_xy=(23.0, 11.0))
    assert np.allclose(wps[0], [1.0, 1.0]) and np.allclose(wps[-1], [23.0, 11.0])
    assert np.allclose(wps[1:-1], d.centroids[[3, 23]])
    one = d.path_to_waypoints([5], start_xy=(26.0, 1.0))
    assert np.allclose(one, [[26.0, 1.0], d.centroids[5]])
    # shortcut in free space: straight to the end
    sc = d.path_to_waypoints(path, start_xy=(1.0, 1.0), shortcut=True)
    assert np.allclose(sc, [[1.0, 1.0], d.centroids[24]])
    assert polyline_length_m(sc) == pytest.approx(math.dist((1.0, 1.0), d.centroids[24]))


def test_shortcut_waypoints_keep_clear_of_obstacles(ugv):

    path = pursuit_channel(ugv, (5.0, 5.0), (95.0, 95.0))
    for shortcut in (False, True):
        wps = ugv.path_to_waypoints(path, start_xy=(5.0, 5.0), shortcut=shortcut)
        for a, b in zip(wps[:-1], wps[1:], strict=False):
            seg = LineString([a, b])
            assert min(seg.distance(Polygon(o)) for o in OBSTACLES) >= ugv.radius_m - 1e-9
    assert len(ugv.path_to_waypoints(path, shortcut=True)) <= len(ugv.path_to_waypoints(path))


# ---------------------------------------------------------------------- C-targets
def _sample_c_target(rng, p, heading, hw, vmax, horizon, sigma, fov, n):
    th = heading + rng.uniform(-hw, hw, n)
    s = vmax * rng.random(n)
    t = horizon * rng.random(n)
    pos = p + (s * t)[:, None] * np.column_stack([np.cos(th), np.sin(th)])
    def disk(radius):
        a = rng.uniform(-np.pi, np.pi, n)
        rr = radius * np.sqrt(rng.random(n))
        return rr[:, None] * np.column_stack([np.cos(a), np.sin(a)])
    return pos + disk(sigma) + disk(fov)


@pytest.mark.parametrize("hw", [0.3, np.pi / 4, np.pi / 2])
def test_c_target_contains_reachable_sensor_positions_and_is_tight(hw):
    """Prop 1 / Def 10 by Monte Carlo: every sensor position whose FOV can contain a
    reachable target position lies in the C-target; area = Steiner formula of the
    sector grown by sigma + r (sector convex for hw <= pi/2)."""
    rng = np.random.default_rng(11)
    p, v = np.array([50.0, 40.0]), np.array([0.6, 0.8])
    horizon, vmax, sigma, fov = 8.0, 1.5, 2.0, 10.0
    ct = c_target(p, v, horizon, fov, hw, vmax, sigma)
    pts = _sample_c_target(rng, p, math.atan2(v[1], v[0]), hw, vmax, horizon, sigma, fov, 20000)
    assert np.all(shapely.intersects_xy(ct, pts[:, 0], pts[:, 1]))
    big_r, g = vmax * horizon, sigma + fov
    steiner = hw * big_r**2 + (2 * big_r + 2 * hw * big_r) * g + math.pi * g**2
    assert ct.area == pytest.approx(steiner, rel=0.01)
    # nothing beyond reach + growth from the apex
    far = np.max(np.hypot(*(shapely.get_coordinates(ct) - p).T))
    assert far <= (big_r + g) * 1.01


def test_c_target_disk_when_speed_is_zero_or_cone_is_full():
    ct = c_target((10.0, 10.0), (0.0, 0.0), 10.0, 5.0, 0.5, 1.0, 1.0)
    assert ct.area == pytest.approx(math.pi * 16.0**2, rel=0.01)
    assert ct.contains(Point(10.0 - 15.0, 10.0))  # behind the (undefined) heading
    full = c_target((10.0, 10.0), (1.0, 0.0), 10.0, 5.0, math.pi, 1.0, 0.0)
    assert full.area == pytest.approx(math.pi * 15.0**2, rel=0.01)
    cone = c_target((10.0, 10.0), (1.0, 0.0), 10.0, 5.0, 0.5, 1.0, 0.0)
    assert not cone.contains(Point(10.0 - 8.0, 10.0))  # behind the heading, beyond the FOV
    assert cone.contains(Point(10.0 + 14.0, 10.0))
    with pytest.raises(ValueError):
        c_target((0.0, 0.0), (1.0, 0.0), -1.0, 5.0, 0.5, 1.0)


def test_observation_labels_eq21_against_brute_force(ugv):
    cts = [
        c_target((30.0, 50.0), (1.0, 0.0), 10.0, 10.0, math.pi / 3, 1.5, 1.0),
        c_target((45.0, 55.0), (0.0, -1.0), 10.0, 10.0, math.pi / 3, 1.5, 1.0),
        Polygon(),
    ]
    p_r, owner = observation_labels(ugv, cts)
    # independent: loop over cells with shapely Points
    member = np.array([[ct.intersects(Point(c)) and f for c, f in zip(ugv.centroids, ugv.free, strict=True)]
                       for ct in cts[:2]])
    counts = member.sum(axis=1)
    assert np.all(counts > 0)
    expected = (member / counts[:, None]).sum(axis=0)
    assert np.allclose(p_r, expected)
    # one C-target: its observation cells carry total probability 1, uniformly (eq. 21)
    single, own1 = observation_labels(ugv, cts[:1])
    assert single.sum() == pytest.approx(1.0)
    assert np.allclose(single[member[0]], 1.0 / counts[0]) and np.all(single[~member[0]] == 0)
    assert np.all(own1[member[0]] == 0)
    assert np.all(p_r[~ugv.free] == 0)
    both = member[0] & member[1]
    assert both.any()
    assert np.all(owner[both] == (0 if counts[0] <= counts[1] else 1))
    assert np.all(owner[member[0] & ~member[1]] == 0)
    assert np.all(owner[~member.any(axis=0)] == -1)


def test_build_and_label_are_fast():
    """Performance guard (generous bounds; measured figures in the report)."""
    t0 = time.perf_counter()
    d = Decomposition(100.0, 1.0, OBSTACLES, RECT, 10.0)  # 100 x 100 cells
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    observation_labels(d, [c_target((50.0, 50.0), (1.0, 0.0), 10.0, 10.0, 1.0, 1.5, 1.0)])
    t_label = time.perf_counter() - t0
    assert d.n_cells == 10000
    assert t_build < 0.5 and t_label < 0.1


def test_connected_labels_number_components_like_scipy() -> None:
    """The numpy union-find gives scipy's labels (components in order of their smallest node),
    on random graphs with isolated nodes, self-loops and repeated arcs."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(1, 400))
        arcs = rng.integers(0, n, (int(rng.integers(0, 2 * n)), 2))
        adj = coo_matrix((np.ones(len(arcs)), (arcs[:, 0], arcs[:, 1])), shape=(n, n))
        assert connected_labels(n, arcs).tolist() == connected_components(adj, directed=False)[1].tolist()
    # a long path (many pointer-jumping rounds) is one component
    path = np.column_stack([np.arange(999, 0, -1), np.arange(998, -1, -1)])
    assert set(connected_labels(1000, path).tolist()) == {0}


def test_a_sensor_process_loads_neither_scipy_nor_networkx() -> None:
    """agents.sensor imports only what a sensor uses (issue 9: lean processes). (numba imports
    the bare ``scipy`` package to check its version; none of scipy's subpackages is loaded.)"""
    heavy = ("scipy.sparse", "scipy.optimize", "scipy.spatial", "networkx", "matplotlib", "mcap", "filterpy")
    code = f"import sys, agents.sensor; print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
