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
    detection_values,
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


def _simple_paths_from(d: Decomposition, s: int):
    """Every simple path of G starting at ``s`` (``[s]`` included), by depth-first search."""
    adj = {u: sorted(d.graph[u]) for u in d.graph}
    path, on = [s], {s}

    def dfs():
        yield list(path)
        for v in adj[path[-1]]:
            if v not in on:
                path.append(v)
                on.add(v)
                yield from dfs()
                on.discard(path.pop())

    yield from dfs()


def _brute_force_eq23(d: Decomposition, s: int, ps, pr, w_s, w_r, w_d, shift=0.0, goals=None):
    """``(best value, best path)`` of eq. (23) over every end cell and every simple path
    from ``s``, each arc's eq. (4) reward summed one by one (no telescoping), less
    ``shift`` per arc; "stay" (``[s]``, value 0) included. ``goals``: allowed end cells."""
    best, best_path = 0.0, [s]
    for p in _simple_paths_from(d, s):
        if len(p) < 2 or (goals is not None and p[-1] not in goals):
            continue
        v = 0.0
        for a, b in zip(p[:-1], p[1:], strict=False):
            dab = math.dist(d.centroids[a], d.centroids[b])
            v += w_s * (ps[b] - ps[a]) + w_r * pr[b] - w_d * dab - shift  # eq. (4), eq. (20)
        if v > best + 1e-12:
            best, best_path = v, p
    return best, best_path


def _random_case(rng, n, pr_max=1.0):
    blocked = rng.random(n * n) < 0.2
    start = int(rng.integers(n * n))
    blocked[start] = False
    d = _grid_with_blocked(n, blocked)
    ps = rng.random(n * n) * 0.3
    pr = np.where(rng.random(n * n) < 0.5, rng.random(n * n) * pr_max, 0.0) * d.free
    return d, start, ps, pr


@pytest.mark.parametrize("n, trials", [(3, 30), (4, 30), (5, 3)])
def test_detection_goal_and_channel_are_unshifted_eq23_brute_force(n, trials):
    """With M = 0 (w_R max P_R <= w_d cell_m), kappa_f and the channel are the maximum of the
    *unshifted* eq. (23) over every cell ("stay" included) and every simple path."""
    rng = np.random.default_rng(200 + n)
    moved = stayed = 0
    for _ in range(trials):
        d, start, ps, pr = _random_case(rng, n, pr_max=0.1)
        w_s, w_r = rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0)
        w_d = rng.uniform(1.0, 1.5) * w_r * pr.max()  # M = 0: every P_R arc still costs
        assert detection_arc_costs(d, pr, w_r, w_d)[1] == 0.0
        best, best_path = _brute_force_eq23(d, start, ps, pr, w_s, w_r, w_d)
        path = detection_channel(d, start, ps, pr, w_s, w_r, w_d)
        f = detection_goal(d, start, ps, pr, w_s, w_r, w_d)
        assert path[0] == start and path[-1] == f == best_path[-1]
        assert all(d.graph.has_edge(a, b) for a, b in zip(path[:-1], path[1:], strict=False))
        assert len(set(path)) == len(path)
        assert channel_reward(d, path, ps, pr, w_s, w_r, w_d) == pytest.approx(best, abs=1e-9)
        vals = detection_values(d, start, ps, pr, w_s, w_r, w_d)
        assert vals.value[f] == pytest.approx(best, abs=1e-9)
        if len(path) == 1:
            stayed += 1
        else:
            moved += 1
    assert moved > 0 and stayed > 0


def _brute_force_per_end(d: Decomposition, s: int, ps, pr, w_s, w_r, w_d, shift):
    """Per end cell: ``{f: (max J - M |mu|, max J, |mu| of the unshifted maximiser)}`` over
    every simple path from ``s`` (``J`` = eq. 23 summed arc by arc)."""
    best: dict[int, list[float]] = {s: [0.0, 0.0, 0]}
    for p in _simple_paths_from(d, s):
        if len(p) < 2:
            continue
        j = sum(w_s * (ps[b] - ps[a]) + w_r * pr[b] - w_d * math.dist(d.centroids[a], d.centroids[b])
                for a, b in zip(p[:-1], p[1:], strict=False))
        e = best.setdefault(p[-1], [-math.inf, -math.inf, 0])
        e[0] = max(e[0], j - shift * (len(p) - 1))
        if j > e[1]:
            e[1], e[2] = j, len(p) - 1
    return best


@pytest.mark.parametrize("n, trials", [(3, 30), (4, 20)])
def test_detection_with_shift_is_within_the_documented_bound(n, trials):
    """With M > 0: per end cell the channel maximises sum R - M |mu| (brute force); the goal
    maximises the *unshifted* eq. (23) value of those channels; the result is within
    M (|mu*| - |mu_f*|) of the unshifted optimum over every cell and simple path, and equal
    to it whenever the optimum is no longer than the channel to its end cell."""
    rng = np.random.default_rng(300 + n)
    shifted = exact = 0
    for _ in range(trials):
        d, start, ps, pr = _random_case(rng, n)
        w_s, w_r, w_d = rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0), rng.uniform(0.0, 0.3)
        _, shift = detection_arc_costs(d, pr, w_r, w_d)
        if shift == 0:
            continue  # no prize worth more than an arc (the exact test covers it)
        shifted += 1
        ref = _brute_force_per_end(d, start, ps, pr, w_s, w_r, w_d, shift)
        vals = detection_values(d, start, ps, pr, w_s, w_r, w_d)
        assert set(ref) == set(np.flatnonzero(np.isfinite(vals.value)).tolist())
        for f, (best_shifted, _, _) in ref.items():
            mu_f = vals.channel_to(f)
            assert vals.shifted[f] == pytest.approx(best_shifted, abs=1e-9)
            assert vals.hops[f] == len(mu_f) - 1
            assert vals.value[f] == pytest.approx(channel_reward(d, mu_f, ps, pr, w_s, w_r, w_d), abs=1e-9)
        path = detection_channel(d, start, ps, pr, w_s, w_r, w_d)
        got = channel_reward(d, path, ps, pr, w_s, w_r, w_d)
        assert got == pytest.approx(max(vals.value[f] for f in ref), abs=1e-9) and got >= -1e-12
        f_star = max(ref, key=lambda f: ref[f][1])
        j_star, hops_star = ref[f_star][1], ref[f_star][2]
        assert got <= j_star + 1e-9
        assert got >= j_star - shift * max(0, hops_star - vals.hops[f_star]) - 1e-9
        if hops_star <= vals.hops[f_star]:
            assert got == pytest.approx(j_star, abs=1e-9)
            exact += 1
        free = np.flatnonzero(d.free)
        cand = rng.choice(free, max(1, free.size // 3), replace=False)
        path_c = detection_channel(d, start, ps, pr, w_s, w_r, w_d, candidates=cand)
        allowed = [f for f in ref if f in set(cand.tolist()) | {start}]
        assert path_c[-1] in allowed
        assert channel_reward(d, path_c, ps, pr, w_s, w_r, w_d) == pytest.approx(max(vals.value[f] for f in allowed))
    assert shifted >= trials // 2 and exact > 0


def test_shift_changes_the_argmax_when_positive():
    """The documented limit, by hand: with w_R P_R > w_d d the unshifted eq. (23) sweeps
    every observation cell (prize collecting), which a shortest-path search cannot return."""
    d = Decomposition(2.0, 1.0, [], None, 1.0)  # cells 0 1 / 2 3
    ps, pr = np.zeros(4), np.array([0.0, 0.5, 0.5, 0.5])
    best, best_path = _brute_force_eq23(d, 0, ps, pr, 1.0, 1.0, 0.01)
    assert best == pytest.approx(1.5 - 0.03) and len(best_path) == 4  # 0 -> 1 -> 3 -> 2 or 0 -> 2 -> 3 -> 1
    _, shift = detection_arc_costs(d, pr, 1.0, 0.01)
    assert shift == pytest.approx(0.49)
    # shifted, every channel ties at 0: the shifted argmax would be "stay"; the goal is
    # chosen by the unshifted value of the per-cell channels instead: the far corner, 2 arcs
    path = detection_channel(d, 0, ps, pr, 1.0, 1.0, 0.01)
    assert path in ([0, 1, 3], [0, 2, 3])
    got = channel_reward(d, path, ps, pr, 1.0, 1.0, 0.01)
    assert got == pytest.approx(1.0 - 0.02)
    # short of the sweep by at most M (|mu*| - |mu_f*|) = 0.49 * (3 - 1), f* its end cell (1 arc away)
    assert best - got <= shift * 2 + 1e-12


def test_stay_when_every_move_loses():
    d = Decomposition(20.0, 5.0, [], None, 5.0)
    ps = np.full(16, 0.1)
    ps[5] = 0.4  # the sensor's cell is the best: every move loses coverage
    ps[6] = 0.405  # a neighbour gains less than the 5 m it costs at w_d = 0.002
    assert detection_channel(d, 5, ps, np.zeros(16), 1.0, 1.0, 0.002) == [5]
    assert detection_goal(d, 5, ps, np.zeros(16), 1.0, 1.0, 0.002) == 5
    ps[6] = 0.42  # now worth the move
    assert detection_channel(d, 5, ps, np.zeros(16), 1.0, 1.0, 0.002) == [5, 6]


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
    # one round first, untimed: the first call of each compiled kernel loads it from numba's cache
    # (~0.3 s; alone in a fresh process, as `make test` runs this guard, it was inside the ten rounds)
    for i in range(11):
        if i == 1:
            t0 = time.perf_counter()
        cts = [c_target((30.0, 50.0), (1.0, 0.0), 10.0, 10.0, 1.0, 1.5, 1.0)]
        pr, _ = observation_labels(d, cts)
        detection_channel(d, d.cell_of((5.0, 5.0)), ps, pr, 1.0, 1.0, 0.01)
        shortest_channel(d, d.cell_of((5.0, 5.0)), d.cell_of((95.0, 95.0)))
    assert (time.perf_counter() - t0) / 10 < 0.02
