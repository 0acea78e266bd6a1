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

import math

import numpy as np
from numba import njit

__all__ = ["maneuver", "move"]

_FREE, _REFLECT = 1, 0  # the lattice classes of agents.search_memory


@njit(cache=True)
def _maneuver_rows(Mx: np.ndarray, x: np.ndarray, B: int) -> np.ndarray:
    """:func:`maneuver` on ``x`` as rows ``(entry * B + bin, point)``. A zero weight adds ``0 x = +-0``
    to a sum that is never ``-0`` (it starts at ``+0``), which changes nothing when ``x`` is finite:
    then those terms are skipped."""
    rows, nn = x.shape
    finite = True
    for a in range(rows):
        for j in range(nn):
            if not math.isfinite(x[a, j]):
                finite = False
    out = np.zeros((rows, nn))
    for e in range(rows // B):
        for b in range(B):
            xr = x[e * B + b]
            for c in range(B):
                w = Mx[b, c]
                if w == 0.0 and finite:
                    continue
                orow = out[e * B + c]
                for j in range(nn):
                    orow[j] = orow[j] + w * xr[j]
    return out


@njit(cache=True)
def maneuver(Mx: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``out[e, c, r, s] = sum_b Mx[b, c] x[e, b, r, s]``, summed in increasing ``b`` from 0.0."""
    E, B, n, m = x.shape
    return _maneuver_rows(Mx, np.ascontiguousarray(x).reshape(E * B, n * m), B).reshape(E, B, n, m)


@njit(cache=True)
def move(u: np.ndarray, cls: np.ndarray, fx: np.ndarray, fy: np.ndarray, vx: np.ndarray, vy: np.ndarray,
         Mx: np.ndarray, q: float, subs: int) -> np.ndarray:
    """``subs`` sub-steps of the upwind motion and the maneuvers of ``u[entry, bin, row, col]``.

    ``cls`` the lattice classes with a one-point ring; ``fx``, ``fy`` the
    upwind fractions per (entry, bin) slice and sub-step, ``vx``, ``vy`` the slices' velocities
    (their signs pick the directions), ``Mx`` the maneuver matrix, ``q`` the share that
    maneuvers per sub-step.
    """
    E, B, n, m = u.shape
    nn = n * m
    rows = E * B
    cur = np.ascontiguousarray(u).reshape(rows, nn)
    # the class of each point's neighbour east, west, north, south (points row-major: j = r m + c)
    dest = np.empty((4, nn), dtype=np.int8)
    free = np.empty(nn, dtype=np.bool_)
    for r in range(n):
        for c in range(m):
            j = r * m + c
            dest[0, j] = cls[1 + r, 2 + c]
            dest[1, j] = cls[1 + r, c]
            dest[2, j] = cls[2 + r, 1 + c]
            dest[3, j] = cls[r, 1 + c]
            free[j] = cls[1 + r, 1 + c] == _FREE
    f = np.empty(rows)
    for _sub in range(subs):
        new = cur.copy()
        blocked = np.zeros((rows, nn))
        for d in range(4):
            dr, dc = (0, 1) if d == 0 else (0, -1) if d == 1 else (1, 0) if d == 2 else (-1, 0)
            moving = False
            for e in range(E):
                for b in range(B):
                    s = e * B + b
                    if d == 0:
                        f[s] = fx[e, b] if vx[e, b] > 0 else 0.0
                    elif d == 1:
                        f[s] = fx[e, b] if vx[e, b] < 0 else 0.0
                    elif d == 2:
                        f[s] = fy[e, b] if vy[e, b] > 0 else 0.0
                    else:
                        f[s] = fy[e, b] if vy[e, b] < 0 else 0.0
                    if f[s] != 0.0:
                        moving = True
            if not moving:
                continue
            dd = dest[d]
            for s in range(rows):
                fe = f[s]
                ur = cur[s]
                nr = new[s]
                br = blocked[s]
                for j in range(nn):
                    flow = fe * ur[j]
                    reflect = dd[j] == _REFLECT
                    nr[j] = nr[j] - (0.0 if reflect else flow)   # leaves: to a free point or out of the AOI
                    br[j] = br[j] + (flow if reflect else 0.0)   # stays, and maneuvers (forced)
                # what arrives at (r, c) from (r - dr, c - dc), when (r, c) is free
                for r in range(max(dr, 0), n + min(dr, 0)):
                    for c in range(max(dc, 0), m + min(dc, 0)):
                        j = r * m + c
                        flow = fe * ur[j - dr * m - dc]
                        nr[j] = nr[j] + (flow if free[j] else 0.0)
        mb = _maneuver_rows(Mx, blocked, B)
        for s in range(rows):
            for j in range(nn):
                new[s, j] = new[s, j] + (mb[s, j] - blocked[s, j])
        mn = _maneuver_rows(Mx, new, B)
        keep = 1.0 - q
        out = np.empty((rows, nn))
        for s in range(rows):
            for j in range(nn):
                a = keep * new[s, j] + q * mn[s, j]
                out[s, j] = a if (a > 0.0 or a != a) else 0.0  # np.maximum(a, 0.0)
        cur = out
    return cur.reshape(E, B, n, m)


@njit(cache=True)
def seen_grid(gx: np.ndarray, gy: np.ndarray, disks: np.ndarray, h: float) -> np.ndarray:
    """Which lattice points lie in at least one disk ``[x, y, r]``: ``(px - x)^2 + (py - y)^2 <= r^2``
    in float64 (``r^2`` as ``r * r``), for the points ``(gx, gy)`` of the regular lattice (column ``c``
    at ``x = (c + 1/2) h``; NaN where there is no point, which no disk contains).

    Each finite disk tests the index window of its bounding box, widened by one point on each side
    (rounding cannot leave out a point the test would accept); a disk with a non-finite value tests
    every point. The same test on the same operands as the dense ``points x disks`` array.
    """
    n, m = gx.shape
    seen = np.zeros((n, m), dtype=np.bool_)
    for q in range(disks.shape[0]):
        x = disks[q, 0]
        y = disks[q, 1]
        r = disks[q, 2]
        r2 = r * r
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(r):
            reach = abs(r)  # the test squares r: a negative radius reaches as far as its absolute value
            # clipped to the lattice as floats, then made indices (a far disk: an empty window)
            c0 = int(min(max(math.floor((x - reach) / h - 0.5) - 1.0, 0.0), float(m)))
            c1 = int(min(max(math.ceil((x + reach) / h - 0.5) + 1.0, -1.0), m - 1.0))
            r0 = int(min(max(math.floor((y - reach) / h - 0.5) - 1.0, 0.0), float(n)))
            r1 = int(min(max(math.ceil((y + reach) / h - 0.5) + 1.0, -1.0), n - 1.0))
        else:
            c0, c1, r0, r1 = 0, m - 1, 0, n - 1
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                dx = gx[row, col] - x
                dy = gy[row, col] - y
                if dx * dx + dy * dy <= r2:
                    seen[row, col] = True
    return seen
