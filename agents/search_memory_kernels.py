"""Compiled motion of the search memory (:meth:`agents.search_memory.SearchMemory.advance`).

numba ``@njit(cache=True)``, cached like :mod:`agents.coverage_kernels`, without fastmath:
LLVM may neither reassociate nor fuse, so each float64 operation below is the one written.

:func:`move` is the upwind scheme and the maneuvers of the numpy code it replaced, operation
for operation and element for element in the same order: per direction (east, west, north,
south; a direction none of whose slices moves is skipped, as before) a point first loses its
outflow, then gains what its upwind neighbour sends; mass blocked by an obstacle or a wall
maneuvers (``new += M(blocked) - blocked``); then ``max((1 - q) new + q M(new), 0)``, with
``np.maximum``'s ``+0.0`` for ``-0.0`` and its NaN. The maneuver ``M(x)[e, c] = sum_b M[b, c]
x[e, b]`` sums over ``b`` in increasing order from ``0.0``, the order ``numpy.einsum("bc,ebrs->ecrs")``
sums in (tested against it, and the whole update against the numpy code, bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["maneuver", "move"]

_FREE, _REFLECT = 1, 0  # the lattice classes of agents.search_memory


@njit(cache=True)
def maneuver(Mx: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``out[e, c, r, s] = sum_b Mx[b, c] x[e, b, r, s]``, summed in increasing ``b`` from 0.0."""
    E, B, n, m = x.shape
    out = np.zeros((E, B, n, m))
    for e in range(E):
        for b in range(B):
            for c in range(B):
                w = Mx[b, c]
                for r in range(n):
                    for s in range(m):
                        out[e, c, r, s] = out[e, c, r, s] + w * x[e, b, r, s]
    return out


@njit(cache=True)
def move(u: np.ndarray, cls: np.ndarray, fx: np.ndarray, fy: np.ndarray, vx: np.ndarray, vy: np.ndarray,
         Mx: np.ndarray, q: float, subs: int) -> np.ndarray:
    """``subs`` sub-steps of the upwind motion and the maneuvers of ``u[entry, bin, row, col]``.

    ``cls`` the lattice classes with a one-point ring, ``fx``, ``fy`` the upwind fractions per
    (entry, bin) slice and sub-step, ``vx``, ``vy`` the slices' velocities (their signs pick the
    directions), ``Mx`` the maneuver matrix, ``q`` the share that maneuvers per sub-step.
    """
    E, B, n, _ = u.shape
    f = np.empty((E, B))
    for _sub in range(subs):
        new = u.copy()
        blocked = np.zeros_like(u)
        for d in range(4):
            dr, dc = (0, 1) if d == 0 else (0, -1) if d == 1 else (1, 0) if d == 2 else (-1, 0)
            moving = False
            for e in range(E):
                for b in range(B):
                    if d == 0:
                        f[e, b] = fx[e, b] if vx[e, b] > 0 else 0.0
                    elif d == 1:
                        f[e, b] = fx[e, b] if vx[e, b] < 0 else 0.0
                    elif d == 2:
                        f[e, b] = fy[e, b] if vy[e, b] > 0 else 0.0
                    else:
                        f[e, b] = fy[e, b] if vy[e, b] < 0 else 0.0
                    if f[e, b] != 0.0:
                        moving = True
            if not moving:
                continue
            for e in range(E):
                for b in range(B):
                    fe = f[e, b]
                    for r in range(n):
                        for c in range(n):
                            flow = fe * u[e, b, r, c]
                            dest = cls[1 + r + dr, 1 + c + dc]  # the class of the point's neighbour
                            new[e, b, r, c] = new[e, b, r, c] - (flow if dest != _REFLECT else 0.0)
                            blocked[e, b, r, c] = blocked[e, b, r, c] + (flow if dest == _REFLECT else 0.0)
                    # what arrives at (r, c) from (r - dr, c - dc), a free point's upwind neighbour
                    for r in range(max(dr, 0), n + min(dr, 0)):
                        for c in range(max(dc, 0), n + min(dc, 0)):
                            flow = fe * u[e, b, r - dr, c - dc]
                            new[e, b, r, c] = new[e, b, r, c] + (flow if cls[1 + r, 1 + c] == _FREE else 0.0)
        mb = maneuver(Mx, blocked)
        for e in range(E):
            for b in range(B):
                for r in range(n):
                    for c in range(n):
                        new[e, b, r, c] = new[e, b, r, c] + (mb[e, b, r, c] - blocked[e, b, r, c])
        mn = maneuver(Mx, new)
        keep = 1.0 - q
        out = np.empty_like(u)
        for e in range(E):
            for b in range(B):
                for r in range(n):
                    for c in range(n):
                        a = keep * new[e, b, r, c] + q * mn[e, b, r, c]
                        out[e, b, r, c] = a if (a > 0.0 or a != a) else 0.0  # np.maximum(a, 0.0)
        u = out
    return u
