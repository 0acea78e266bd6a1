"""The compiled searches of agents.planner_kernels give the heapq searches' results, exactly.

The references below are the planner's searches as they were written in Python (``heapq`` on
``(key, node)`` tuples): distances, parents, hop counts and A* paths must be equal element for
element on random graphs, with costs drawn so that ties are common (small integers, zeros)
and with costs that are not exactly representable sums (random floats).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from agents import planner_kernels as gk
from agents.decomposition import Decomposition
from agents.planner import astar_channel, detection_arc_costs, detection_values

TINY = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])


def ref_dijkstra(indptr: list[int], nbr: list[int], cost: list[float], start: int):
    n = len(indptr) - 1
    dist = [math.inf] * n
    parent = [-1] * n
    hops = [-1] * n
    done = [False] * n
    dist[start] = 0.0
    hops[start] = 0
    heap = [(0.0, start)]
    while heap:
        du, u = heapq.heappop(heap)
        if done[u]:
            continue
        done[u] = True
        for a in range(indptr[u], indptr[u + 1]):
            v = nbr[a]
            nd = du + cost[a]
            if nd < dist[v]:
                dist[v] = nd
                parent[v] = u
                hops[v] = hops[u] + 1
                heapq.heappush(heap, (nd, v))
    return np.asarray(dist), np.asarray(parent), np.asarray(hops)


def ref_astar(indptr: list[int], nbr: list[int], cost: list[float], h: list[float], start: int, goal: int):
    n = len(indptr) - 1
    g = [math.inf] * n
    parent = [-1] * n
    closed = [False] * n
    g[start] = 0.0
    heap = [(h[start], start)]
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        if u == goal:
            path = [u]
            while u != start:
                u = parent[u]
                path.append(u)
            return path[::-1]
        closed[u] = True
        for a in range(indptr[u], indptr[u + 1]):
            v = nbr[a]
            if closed[v]:
                continue
            nd = g[u] + cost[a]
            if nd < g[v]:
                g[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd + h[v], v))
    return []


def _random_grid(rng: np.random.Generator, n: int) -> Decomposition:
    blocked = rng.random(n * n) < 0.25
    obstacles = []
    for k in np.flatnonzero(blocked):
        cx, cy = (k % n) + 0.5, (k // n) + 0.5
        obstacles.append(np.array([[cx - 0.2, cy - 0.2], [cx + 0.2, cy - 0.2], [cx + 0.2, cy + 0.2],
                                   [cx - 0.2, cy + 0.2]]))
    return Decomposition(float(n), 1.0, obstacles, TINY, 1.0)


def _costs(rng: np.random.Generator, m: int, kind: str) -> np.ndarray:
    if kind == "ties":
        return rng.integers(0, 3, m).astype(float)  # many equal keys, zero-cost arcs
    if kind == "floats":
        return rng.random(m) * 0.1 + rng.choice([0.0, 1e-3], m)
    return np.full(m, 0.25)  # every path of one length ties


@pytest.mark.parametrize("kind", ["ties", "floats", "uniform"])
@pytest.mark.parametrize("seed", range(6))
def test_dijkstra_equals_the_heapq_search(kind, seed):
    rng = np.random.default_rng([seed, 1])
    d = _random_grid(rng, int(rng.integers(3, 16)))
    indptr, nbr = d.adjacency_lists
    cost = _costs(rng, len(nbr), kind)
    for start in rng.choice(np.flatnonzero(d.free), size=min(5, int(d.free.sum())), replace=False):
        want = ref_dijkstra(indptr, nbr, cost.tolist(), int(start))
        got = gk.dijkstra(np.asarray(indptr, dtype=np.int64), np.asarray(nbr, dtype=np.int64), cost, int(start))
        for w, g in zip(want, got, strict=True):
            assert np.array_equal(w, g)
            assert g.dtype == (np.float64 if w.dtype.kind == "f" else np.int64)


@pytest.mark.parametrize("kind", ["ties", "floats", "uniform"])
@pytest.mark.parametrize("seed", range(6))
def test_astar_equals_the_heapq_search(kind, seed):
    rng = np.random.default_rng([seed, 2])
    d = _random_grid(rng, int(rng.integers(3, 16)))
    indptr, nbr = d.adjacency_lists
    cost = _costs(rng, len(nbr), kind)
    free = np.flatnonzero(d.free)
    for _ in range(8):
        s, t = (int(x) for x in rng.choice(free, size=2))
        h = np.hypot(*(d.centroids - d.centroids[t]).T) * (float(cost.min()) if kind != "uniform" else 0.25)
        want = ref_astar(indptr, nbr, cost.tolist(), h.tolist(), s, t)
        got = gk.astar(np.asarray(indptr, dtype=np.int64), np.asarray(nbr, dtype=np.int64), cost, h, s, t)
        assert [int(x) for x in got] == want
        if d.component[s] == d.component[t]:
            assert astar_channel(d, s, t, cost, h) == want


def test_detection_values_are_the_heapq_search():
    """detection_values through the kernel: the same shifted values, parents and hops."""
    rng = np.random.default_rng(7)
    d = _random_grid(rng, 12)
    indptr, nbr = d.adjacency_lists
    for _ in range(5):
        ps = rng.random(d.n_cells) * 0.3
        pr = np.where(rng.random(d.n_cells) < 0.2, rng.random(d.n_cells) * 0.05, 0.0)
        start = int(rng.choice(np.flatnonzero(d.free)))
        vals = detection_values(d, start, ps, pr, 1.0, 1.0, 0.002)
        cost, shift = detection_arc_costs(d, pr, 1.0, 0.002)
        dist, parent, hops = ref_dijkstra(indptr, nbr, cost.tolist(), start)
        reach = np.isfinite(dist)
        shifted = np.where(reach, 1.0 * (ps - ps[start]) - dist, -np.inf)
        shifted[start] = 0.0
        assert np.array_equal(vals.shifted, shifted)
        assert np.array_equal(vals.value, np.where(reach, shifted + shift * hops, -np.inf))
        assert np.array_equal(vals.parent, parent) and np.array_equal(vals.hops, hops)


def test_empty_when_unreachable():
    d = Decomposition(3.0, 1.0, [np.array([[1.0, -1.0], [2.0, -1.0], [2.0, 4.0], [1.0, 4.0]])], TINY, 1.0)
    indptr, nbr = (np.asarray(a, dtype=np.int64) for a in d.adjacency_lists)
    cost = np.ones(len(nbr))
    assert len(gk.astar(indptr, nbr, cost, np.zeros(d.n_cells), 0, 2)) == 0
    dist, parent, hops = gk.dijkstra(indptr, nbr, cost, 0)
    assert dist[2] == math.inf and parent[2] == -1 and hops[2] == -1
