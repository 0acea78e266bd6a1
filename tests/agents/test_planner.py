"""Tests for agents.planner: eq. (4) rewards, eq. (23) detection channels by A* (against
brute-force enumeration of all simple paths), pursuit channels and channel lengths."""

from __future__ import annotations

import math
import time

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon

from agents.decomposition import Decomposition, c_target, observation_labels, polyline_length_m
from agents.planner import (
    NoChannel,
    PlanningError,
    arc_rewards,
    channel_length_m,
    channel_reward,
    detection_arc_costs,
    detection_channel,
    detection_goal,
    pursuit_channel,
    shortest_channel,
)

TINY = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])


def _grid_with_blocked(n: int, blocked: np.ndarray) -> Decomposition:
    """n x n grid of 1 m cells; the cells in ``blocked`` hold a small square obstacle."""
    obstacles = []
    for k in np.flatnonzero(blocked):
        cx, cy = (k % n) + 0.5, (k // n) + 0.5
        obstacles.append(np.array([[cx - 0.2, cy - 0.2], [cx + 0.2, cy - 0.2], [cx + 0.2, cy + 0.2],
                                   [cx - 0.2, cy + 0.2]]))
    d = Decomposition(float(n), 1.0, obstacles, TINY, 1.0)
    assert np.array_equal(d.free, ~blocked)
    return d


def test_arc_rewards_eq4_by_hand():
    d = Decomposition(2.0, 1.0, [], None, 1.0)  # cells 0 1 / 2 3
    ps = np.array([0.1, 0.4, 0.2, 0.3])
    pr = np.array([0.0, 0.5, 0.0, 0.25])
    r = arc_rewards(d, ps, pr, w_s=2.0, w_r=3.0, w_d=0.1).as_dict()
    assert set(r) == {(0, 1), (1, 0), (0, 2), (2, 0), (1, 3), (3, 1), (2, 3), (3, 2)}
    assert r[(0, 1)] == pytest.approx(2.0 * (0.4 - 0.1) + 3.0 * 0.5 - 0.1 * 1.0)
    assert r[(1, 0)] == pytest.approx(2.0 * (0.1 - 0.4) + 0.0 - 0.1)
    assert r[(2, 3)] == pytest.approx(2.0 * 0.1 + 3.0 * 0.25 - 0.1)
    assert channel_reward(d, [0, 1, 3], ps, pr, 2.0, 3.0, 0.1) == pytest.approx(r[(0, 1)] + r[(1, 3)])
    with pytest.raises(ValueError):
        arc_rewards(d, ps[:3], pr, 1.0, 1.0, 1.0)


def _brute_force_best(d: Decomposition, s: int, f: int, ps, pr, w_s, w_r, w_d, shift) -> float:
    if s == f:
        return 0.0
    return max(
        channel_reward(d, p, ps, pr, w_s, w_r, w_d) - shift * (len(p) - 1)
        for p in nx.all_simple_paths(d.graph, s, f)
    )


@pytest.mark.parametrize("n, trials", [(3, 25), (4, 25), (5, 4)])
def test_detection_channel_is_brute_force_optimum(n, trials):
    """A* returns the maximum over all simple channels of sum R - M |mu| (M = the
    documented shift; M = 0 in half of the cases, i.e. exactly eq. 23)."""
    rng = np.random.default_rng(100 + n)
    exact_cases = shifted_cases = 0
    for trial in range(trials):
        blocked = rng.random(n * n) < 0.2
        start = int(rng.integers(n * n))
        blocked[start] = False
        d = _grid_with_blocked(n, blocked)
        ps = rng.random(n * n) * 0.3
        pr = np.where(rng.random(n * n) < 0.5, rng.random(n * n), 0.0) * d.free
        w_s, w_r = rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0)
        w_d = rng.uniform(0.0, 0.3) if trial % 2 else rng.uniform(2.0, 3.0)  # 2nd: M = 0
        path = detection_channel(d, start, ps, pr, w_s, w_r, w_d)
        f = detection_goal(d, start, ps, pr)
        # kappa_f by brute force: best reachable observation cell by P_R + P_S
        comp = nx.node_connected_component(d.graph, start)
        obs = [k for k in comp if pr[k] > 0]
        cand = obs or list(comp)
        assert pr[f] + ps[f] == pytest.approx(max(pr[k] + ps[k] for k in cand))
        assert path[0] == start and path[-1] == f
        assert all(d.graph.has_edge(a, b) for a, b in zip(path[:-1], path[1:], strict=False))
        assert len(set(path)) == len(path)
        _, shift = detection_arc_costs(d, pr, w_r, w_d)
        got = channel_reward(d, path, ps, pr, w_s, w_r, w_d) - shift * (len(path) - 1)
        assert got == pytest.approx(_brute_force_best(d, start, f, ps, pr, w_s, w_r, w_d, shift), abs=1e-9)
        if shift == 0:
            exact_cases += 1
        else:
            shifted_cases += 1
            # the shifted objective is eq. (23) with w_d_eff = w_d + M / cell_m
            w_eff = w_d + shift / d.cell_m
            assert got == pytest.approx(channel_reward(d, path, ps, pr, w_s, w_r, w_eff))
    assert exact_cases > 0 and shifted_cases > 0


def test_detection_costs_nonnegative_and_match_networkx_astar():
    rng = np.random.default_rng(7)
    d = _grid_with_blocked(12, rng.random(144) < 0.15)
    pr = rng.random(144) * 0.5 * d.free
    ps = rng.random(144)
    cost, shift = detection_arc_costs(d, pr, 1.0, 0.05)
    assert np.all(cost >= 0) and shift > 0
    assert cost.min() == pytest.approx(0.0, abs=1e-12)
    start = int(np.flatnonzero(d.free)[0])
    path = detection_channel(d, start, ps, pr, 1.0, 1.0, 0.05)
    tail, head, _ = d.directed_arcs
    w = {(int(a), int(b)): float(c) for a, b, c in zip(tail, head, cost, strict=False)}
    ref = nx.astar_path(d.graph, start, path[-1], weight=lambda u, v, _e: w[(u, v)])
    cost_of = lambda p: sum(w[(a, b)] for a, b in zip(p[:-1], p[1:], strict=False))  # noqa: E731
    assert cost_of(path) == pytest.approx(cost_of(ref))


def test_detection_without_observation_cells_goes_to_best_ps():
    d = Decomposition(20.0, 5.0, [], None, 5.0)
    ps = np.zeros(16)
    ps[10] = 0.7
    path = detection_channel(d, 0, ps, np.zeros(16), 1.0, 1.0, 0.01)
    assert path[-1] == 10 and len(path) == 1 + 2 + 2  # Manhattan: 2 east, 2 north
    assert detection_channel(d, 10, ps, np.zeros(16), 1.0, 1.0, 0.01) == [10]
    assert detection_channel(d, 0, ps, np.zeros(16), 1.0, 1.0, 0.01, goal=3) == [0, 1, 2, 3]


WALL = [np.array([[48.0, -1.0], [52.0, -1.0], [52.0, 101.0], [48.0, 101.0]])]
GATE = [np.array([[48.0, -1.0], [52.0, -1.0], [52.0, 40.0], [48.0, 40.0]]),
        np.array([[48.0, 60.0], [52.0, 60.0], [52.0, 101.0], [48.0, 101.0]])]
RECT = np.array([[-1.0, -0.6], [1.0, -0.6], [1.0, 0.6], [-1.0, 0.6]])


def test_no_channel_errors():
    d = Decomposition(100.0, 5.0, WALL, RECT, 10.0)
    with pytest.raises(NoChannel):
        pursuit_channel(d, (10.0, 50.0), (90.0, 50.0))
    with pytest.raises(NoChannel):
        channel_length_m(d, (10.0, 50.0), (90.0, 50.0))
    with pytest.raises(NoChannel):
        pursuit_channel(d, (10.0, 50.0), (120.0, 50.0))
    with pytest.raises(PlanningError):
        detection_channel(d, d.cell_of((10.0, 50.0)), np.zeros(400), np.zeros(400), 1, 1, 0.01,
                          goal=d.cell_of((90.0, 50.0)))
    assert issubclass(NoChannel, PlanningError)
    # the best cell is across the wall: kappa_f is chosen among reachable cells
    ps = np.zeros(400)
    ps[d.cell_of((90.0, 50.0))] = 1.0
    ps[d.cell_of((20.0, 20.0))] = 0.5
    assert detection_channel(d, d.cell_of((10.0, 50.0)), ps, np.zeros(400), 1, 1, 0.01)[-1] == d.cell_of((20.0, 20.0))


def test_pursuit_channel_is_shortest():
    rng = np.random.default_rng(5)
    for _ in range(10):
        n = 20
        blocked = rng.random(n * n) < 0.25
        d = _grid_with_blocked(n, blocked)
        free = np.flatnonzero(d.free)
        s, g = rng.choice(free, 2, replace=False)
        try:
            ref = nx.shortest_path_length(d.graph, int(s), int(g), weight="d_m")
        except nx.NetworkXNoPath:
            with pytest.raises(NoChannel):
                pursuit_channel(d, d.centroids[s], d.centroids[g])
            continue
        path = pursuit_channel(d, d.centroids[s], d.centroids[g])
        assert path[0] == s and path[-1] == g
        assert sum(d.graph[a][b]["d_m"] for a, b in zip(path[:-1], path[1:], strict=False)) == pytest.approx(ref)
        assert channel_length_m(d, d.centroids[s], d.centroids[g]) == pytest.approx(
            polyline_length_m(d.path_to_waypoints(path, d.centroids[s], d.centroids[g]))
        )


def test_channel_length_detour_and_cache():
    d = Decomposition(100.0, 5.0, GATE, RECT, 10.0)
    a, b = (20.0, 20.0), (80.0, 20.0)
    direct = math.dist(a, b)
    length = channel_length_m(d, a, b)
    path = pursuit_channel(d, a, b)
    assert length == pytest.approx(polyline_length_m(d.path_to_waypoints(path, a, b)))
    assert length > direct + 20.0  # through the gate at y in [40, 60]
    sc = channel_length_m(d, a, b, shortcut=True)
    via_gate = math.dist(a, (50.0, 40.0 + d.radius_m)) + math.dist((50.0, 40.0 + d.radius_m), b)
    assert via_gate - 1e-6 <= sc <= length
    assert channel_length_m(d, a, b) == length  # cached channel, same value
    assert (d.cell_of(a), d.cell_of(b)) in d._cache["pursuit_paths"]
    free_d = Decomposition(100.0, 5.0, [], None, 10.0)
    straight = math.dist((1.0, 1.0), (99.0, 60.0))
    assert channel_length_m(free_d, (1.0, 1.0), (99.0, 60.0), shortcut=True) == pytest.approx(straight)
    assert channel_length_m(free_d, (1.0, 1.0), (3.0, 2.0)) == pytest.approx(math.dist((1.0, 1.0), (3.0, 2.0)))


_box = st.tuples(
    st.floats(5.0, 85.0), st.floats(5.0, 85.0), st.floats(2.0, 25.0), st.floats(2.0, 25.0)
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    boxes=st.lists(_box, min_size=1, max_size=4),
    pick=st.tuples(*[st.floats(0.0, 0.999)] * 6),
    shortcut=st.booleans(),
)
def test_pursuit_waypoints_never_enter_c_obstacles(boxes, pick, shortcut):
    """Property: for start and goal in C_free, every waypoint segment keeps the
    platform's circumradius from every obstacle (so no orientation collides)."""
    obstacles = [np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]) for x, y, w, h in boxes]
    d = Decomposition(100.0, 5.0, obstacles, RECT, 10.0)
    free = np.flatnonzero(d.free)
    assume(free.size > 0)
    r = d.radius_m

    def point(f_cell, fx, fy):  # a point of a free cell, inside the AOI margin: in C_free
        k = free[int(f_cell * free.size)]
        xy = d.centroids[k] + (np.array([fx, fy]) - 0.5) * d.cell_m
        return np.clip(xy, r, 100.0 - r)

    a, b = point(*pick[:3]), point(*pick[3:])
    try:
        path = pursuit_channel(d, a, b)
    except NoChannel:
        assert d.component[d.cell_of(a)] != d.component[d.cell_of(b)]
        return
    wps = d.path_to_waypoints(path, start_xy=a, end_xy=b, shortcut=shortcut)
    polys = [Polygon(o) for o in obstacles]
    for p, q in zip(wps[:-1], wps[1:], strict=False):
        seg = LineString([p, q]) if np.any(p != q) else LineString([p, p + 1e-9])
        for poly in polys:
            assert seg.distance(poly) >= d.radius_m - 1e-9
        assert np.all(np.minimum(p, q) >= d.radius_m - 1e-9) and np.all(np.maximum(p, q) <= 100.0 - d.radius_m + 1e-9)


def test_planning_round_is_fast():
    """Performance guard for one detection round on the paper's 400-cell grid."""
    d = Decomposition(100.0, 5.0, GATE, RECT, 10.0)
    rng = np.random.default_rng(0)
    ps = rng.random(400) * 0.1
    t0 = time.perf_counter()
    for _ in range(10):
        cts = [c_target((30.0, 50.0), (1.0, 0.0), 10.0, 10.0, 1.0, 1.5, 1.0)]
        pr, _ = observation_labels(d, cts)
        detection_channel(d, d.cell_of((5.0, 5.0)), ps, pr, 1.0, 1.0, 0.01)
        shortest_channel(d, d.cell_of((5.0, 5.0)), d.cell_of((95.0, 95.0)))
    assert (time.perf_counter() - t0) / 10 < 0.02
