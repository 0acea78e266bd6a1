"""Compiled graph searches of the planner (eqs. 5, 23), called by :mod:`agents.planner`.

numba ``@njit(cache=True)``, cached like :mod:`agents.coverage_kernels`. Each search is the
planner's ``heapq`` search written with a binary heap of ``(key, node)`` pairs ordered as
Python orders the tuples (key first, then node). Whatever the heap's layout, a pop takes the
least pair present, and two equal pairs are the same entry, so the pops come in the same
order as ``heapq``'s, the same relaxations run with the same float64 sums, and the results
are the same numbers (tested against the ``heapq`` searches on random graphs).

The graph is the CSR adjacency of :class:`agents.decomposition.Decomposition`: the arcs out
of node ``u`` are ``indptr[u]:indptr[u + 1]``, their heads ``nbr`` and costs ``cost``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["dijkstra", "astar"]


@njit(cache=True, inline="always")
def _less(ka: float, na: int, kb: float, nb: int) -> bool:
    """``(ka, na) < (kb, nb)`` as Python compares tuples."""
    return ka < kb or (ka == kb and na < nb)


@njit(cache=True)
def _push(keys: np.ndarray, nodes: np.ndarray, size: int, k: float, n: int) -> int:
    """Add ``(k, n)`` to the heap ``keys[:size], nodes[:size]``; returns the new size."""
    j = size
    while j > 0:
        parent = (j - 1) >> 1
        if not _less(k, n, keys[parent], nodes[parent]):
            break
        keys[j] = keys[parent]
        nodes[j] = nodes[parent]
        j = parent
    keys[j] = k
    nodes[j] = n
    return size + 1


@njit(cache=True)
def _pop(keys: np.ndarray, nodes: np.ndarray, size: int) -> tuple[float, int, int]:
    """Remove the least pair of the heap: ``(key, node, new size)``."""
    k0 = keys[0]
    n0 = nodes[0]
    size -= 1
    if size > 0:
        k = keys[size]
        n = nodes[size]
        j = 0
        while True:
            c = 2 * j + 1
            if c >= size:
                break
            if c + 1 < size and _less(keys[c + 1], nodes[c + 1], keys[c], nodes[c]):
                c += 1
            if not _less(keys[c], nodes[c], k, n):
                break
            keys[j] = keys[c]
            nodes[j] = nodes[c]
            j = c
        keys[j] = k
        nodes[j] = n
    return k0, n0, size


@njit(cache=True)
def dijkstra(indptr: np.ndarray, nbr: np.ndarray, cost: np.ndarray,
             start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest paths from ``start`` with non-negative arc costs: ``(dist, parent, hops)``.

    ``dist`` inf, ``parent`` and ``hops`` -1 where unreachable; a node's parent and hops are
    those of the relaxation that last lowered its distance (strictly), as in
    :func:`agents.planner.detection_values`.
    """
    n = indptr.shape[0] - 1
    dist = np.full(n, math.inf)
    parent = np.full(n, -1, dtype=np.int64)
    hops = np.full(n, -1, dtype=np.int64)
    done = np.zeros(n, dtype=np.bool_)
    cap = nbr.shape[0] + 1  # every push but the first follows a strict relaxation of one arc
    keys = np.empty(cap)
    nodes = np.empty(cap, dtype=np.int64)
    dist[start] = 0.0
    hops[start] = 0
    size = _push(keys, nodes, 0, 0.0, start)
    while size > 0:
        du, u, size = _pop(keys, nodes, size)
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
                size = _push(keys, nodes, size, nd, v)
    return dist, parent, hops


@njit(cache=True)
def astar(indptr: np.ndarray, nbr: np.ndarray, cost: np.ndarray, h: np.ndarray, start: int,
          goal: int) -> np.ndarray:
    """The A* channel from ``start`` to ``goal`` (both included; empty if unreachable), as
    :func:`agents.planner.astar_channel` searches it (``h`` a consistent heuristic)."""
    n = indptr.shape[0] - 1
    g = np.full(n, math.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    cap = nbr.shape[0] + 1
    keys = np.empty(cap)
    nodes = np.empty(cap, dtype=np.int64)
    g[start] = 0.0
    size = _push(keys, nodes, 0, h[start], start)
    while size > 0:
        _f, u, size = _pop(keys, nodes, size)
        if closed[u]:
            continue
        if u == goal:
            m = 1
            x = u
            while x != start:
                x = parent[x]
                m += 1
            path = np.empty(m, dtype=np.int64)
            x = u
            for j in range(m - 1, -1, -1):
                path[j] = x
                if j:
                    x = parent[x]
            return path
        closed[u] = True
        gu = g[u]
        for a in range(indptr[u], indptr[u + 1]):
            v = nbr[a]
            if closed[v]:
                continue
            nd = gu + cost[a]
            if nd < g[v]:
                g[v] = nd
                parent[v] = u
                size = _push(keys, nodes, size, nd + h[v], v)
    return np.empty(0, dtype=np.int64)
