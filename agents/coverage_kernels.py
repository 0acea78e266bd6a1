"""Compiled kernels of the track coverage (eqs. 6-20), called by :mod:`agents.coverage`.

numba ``@njit(cache=True)``: the machine code is cached beside this file (numba's
``__pycache__`` when it is writable, else numba's user cache dir; ``NUMBA_CACHE_DIR``
overrides both), so only the first process after an install pays the compile
(``bench/bench_coverage.py`` reports it separately from the steady state).

Every kernel works on the near-intersection distance of eq. (15) at ``t = T``:

    s_i(theta) = along - sqrt(r_i^2 - perp^2)   (0 inside the disk, inf outside the cone),
    along = (c_i - p) . u(theta),  perp = (c_i - p) x u(theta),

where ``theta`` is in the heading cone K_theta of eqs. (7)-(11) exactly when ``along > 0``
and ``|perp| <= r_i``. A sensor is looked at only where ``||c_i - p|| - r_i <= reach``
(sparsity: most sensors are out of reach of most points).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "kth_near",
    "leg_probability_edges",
    "gain_local",
    "gain_lattice",
    "gain_scatter",
    "walk_table",
    "mix_eval",
]

INF = math.inf
#: fastmath flags that let LLVM vectorise the heading sums (re-association) but keep the
#: IEEE semantics of inf and NaN, which the kernels compare against
_REASSOC = {"reassoc", "nsz", "contract"}


@njit(cache=True, inline="always")
def _near(rx: float, ry: float, r: float, c: float, s: float) -> float:
    """s(theta) of one disk at relative position (rx, ry) = centre - point, outside the disk."""
    along = rx * c + ry * s
    perp = rx * s - ry * c
    disc = r * r - perp * perp
    if along <= 0.0 or disc < 0.0:
        return INF
    v = along - math.sqrt(disc)
    return v if v > 0.0 else 0.0


@njit(cache=True, inline="always")
def _wraps(lo: float, step: float, H: int) -> tuple[int, int]:
    """The 2 pi wraps m (range(mlo, mhi)) under which a cone (bearing in [-pi, pi]) can meet the grid."""
    if step == 0.0:
        return 0, 1
    two_pi = 2.0 * math.pi
    return int(math.floor((lo - two_pi) / two_pi)), int(math.ceil((lo + H * step + two_pi) / two_pi)) + 1


@njit(cache=True, inline="always")
def _cone_base(rx: float, ry: float, r: float) -> tuple[float, float]:
    """(alpha, bearing) of the heading cone (eq. 7) of the disk at (rx, ry) = centre - point, outside it."""
    d = math.sqrt(rx * rx + ry * ry)
    return math.asin(min(r / d, 1.0)), math.atan2(ry, rx)


@njit(cache=True, inline="always")
def _cone_span(alpha: float, bearing: float, lo: float, step: float, H: int, m: int) -> tuple[int, int]:
    """:func:`_cone_range` from the cone's (alpha, bearing) of :func:`_cone_base` (computed once
    for every wrap m; the same numbers)."""
    if step == 0.0:
        return (0, H) if m == 0 else (0, 0)
    beta = bearing + 2.0 * math.pi * m
    j0 = int(math.ceil((beta - alpha - lo) / step - 0.5 - 1e-6))
    j1 = int(math.floor((beta + alpha - lo) / step - 0.5 + 1e-6)) + 1
    return max(j0, 0), min(j1, H)


@njit(cache=True, inline="always")
def _cone_range(rx: float, ry: float, r: float, lo: float, step: float, H: int, m: int) -> tuple[int, int]:
    """Heading indices ``[j0, j1)`` of the midpoint grid ``lo + (j + 1/2) step`` that may lie in the
    heading cone (eq. 11) of the disk at (rx, ry), for the 2 pi m wrap of the cone; ``_near``
    decides exactly. The whole grid when ``step == 0`` (one heading) and for ``m == 0``."""
    if step == 0.0:
        return (0, H) if m == 0 else (0, 0)
    alpha, bearing = _cone_base(rx, ry, r)
    return _cone_span(alpha, bearing, lo, step, H, m)


_GRID_MIN_SENSORS = 24  # from this many sensors kth_near looks them up by a grid


@njit(cache=True)
def _sensor_grid(sen: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, float, float, int, int]:
    """Sensors bucketed on a square grid of side ``cell``: (order, start, x0, y0, nx, ny);
    bucket ``b = by * nx + bx`` holds ``order[start[b]:start[b + 1]]``."""
    N = sen.shape[0]
    x0 = sen[:, 0].min()
    y0 = sen[:, 1].min()
    nx = int((sen[:, 0].max() - x0) / cell) + 1
    ny = int((sen[:, 1].max() - y0) / cell) + 1
    key = np.empty(N, dtype=np.int64)
    for i in range(N):
        key[i] = int((sen[i, 1] - y0) / cell) * nx + int((sen[i, 0] - x0) / cell)
    order = np.argsort(key, kind="mergesort")
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(N):
        start[key[i] + 1] += 1
    for b in range(nx * ny):
        start[b + 1] += start[b]
    return order, start, x0, y0, nx, ny


@njit(cache=True)
def kth_near(pts: np.ndarray, sen: np.ndarray, cos_t: np.ndarray, sin_t: np.ndarray, reach: float,
             k: int, lo: float, step: float) -> np.ndarray:
    """The k smallest near distances per point and heading: out[p, j, h] = s_(j+1)(theta_h), (P, k, H).

    ``theta_h = lo + (h + 1/2) step`` (cos_t, sin_t of them). inf where fewer than j + 1
    sensors reach. Sensors with ``d - r > reach`` are skipped; outside a disk only the
    headings of its cone are visited. With many sensors (and finite values), each point
    only looks at the sensors of the 3 x 3 cells around it on a grid of side
    ``reach + max r`` (with a margin): every sensor that passes the reach test is among
    them. The k smallest values do not depend on the order the sensors come in, so the
    result is the same array.
    """
    P = pts.shape[0]
    N = sen.shape[0]
    H = cos_t.shape[0]
    out = np.full((P, k, H), INF)
    mlo, mhi = _wraps(lo, step, H)
    grid = N >= _GRID_MIN_SENSORS and P > 0
    if grid:
        for i in range(N):
            if not (math.isfinite(sen[i, 0]) and math.isfinite(sen[i, 1]) and math.isfinite(sen[i, 2])):
                grid = False
        rmax = np.abs(sen[:, 2]).max() if N else 0.0
        cell = (reach + rmax) * (1.0 + 1e-9) + 1e-9
        if not (math.isfinite(cell) and cell > 0.0):
            grid = False
    if grid:
        order, start, gx0, gy0, gnx, gny = _sensor_grid(sen, cell)
    else:
        order, start, gx0, gy0, gnx, gny = np.arange(N), np.array([0, N]), 0.0, 0.0, 1, 1
    near = np.empty(N, dtype=np.int64)
    for p in range(P):
        px = pts[p, 0]
        py = pts[p, 1]
        nn = 0
        if grid:
            fx = (px - gx0) / cell
            fy = (py - gy0) / cell
            if not (math.isfinite(fx) and math.isfinite(fy)):
                for i in range(N):  # a point at no place of the grid: every sensor, as without it
                    near[nn] = i
                    nn += 1
            else:
                bx = int(math.floor(fx))
                by = int(math.floor(fy))
                for yy in range(max(by - 1, 0), min(by + 2, gny)):
                    for xx in range(max(bx - 1, 0), min(bx + 2, gnx)):
                        b = yy * gnx + xx
                        for q in range(start[b], start[b + 1]):
                            near[nn] = order[q]
                            nn += 1
        else:
            for i in range(N):
                near[nn] = i
                nn += 1
        for q in range(nn):
            i = near[q]
            rx = sen[i, 0] - px
            ry = sen[i, 1] - py
            r = sen[i, 2]
            d = math.sqrt(rx * rx + ry * ry)
            if d - r > reach:
                continue
            inside = d <= r
            alpha, bearing = (0.0, 0.0) if inside or step == 0.0 else _cone_base(rx, ry, r)
            for m in range(mlo, mhi):
                if inside:
                    j0, j1 = (0, H) if m == mlo else (0, 0)
                else:
                    j0, j1 = _cone_span(alpha, bearing, lo, step, H, m)
                if k == 1:
                    # the k = 1 buffer is a minimum: out = v unless v >= out (_near written out,
                    # without branches, so that the loop vectorises; the same values)
                    orow = out[p, 0]
                    rr = r * r
                    for h in range(j0, j1):
                        if inside:
                            v = 0.0
                        else:
                            c = cos_t[h]
                            s = sin_t[h]
                            along = rx * c + ry * s
                            perp = rx * s - ry * c
                            disc = rr - perp * perp
                            v = along - math.sqrt(disc if disc > 0.0 else 0.0)
                            v = v if v > 0.0 else 0.0
                            v = INF if (along <= 0.0 or disc < 0.0) else v
                        o = orow[h]
                        orow[h] = o if v >= o else v
                    continue
                for h in range(j0, j1):
                    v = 0.0 if inside else _near(rx, ry, r, cos_t[h], sin_t[h])
                    if v >= out[p, k - 1, h]:
                        continue
                    # insert v into the sorted buffer out[p, :, h]
                    j = k - 1
                    while j > 0 and out[p, j - 1, h] > v:
                        out[p, j, h] = out[p, j - 1, h]
                        j -= 1
                    out[p, j, h] = v
    return out


@njit(cache=True, inline="always")
def _f_speed(u: float, vmin: float, vmax: float) -> float:
    """F(u) = P(v >= u), v uniform on [vmin, vmax] (a step when vmin == vmax)."""
    if vmax == vmin:
        return 1.0 if u <= vmax else 0.0
    f = (vmax - u) / (vmax - vmin)
    if f < 0.0:
        return 0.0
    if f > 1.0:
        return 1.0
    return f


@njit(cache=True, inline="always")
def mix_eval(x: float, xp: np.ndarray, fp: np.ndarray, step: bool, dts: np.ndarray, pmf: np.ndarray,
             vmax: float) -> float:
    """G(s) = sum_j f_t(dt_j) F(s / dt_j): ``np.interp`` on (xp, fp), or per duration for a step F.

    G(inf) = 0 (beyond every leg's reach), G(s <= 0) = G(0).
    """
    if step:
        g = 0.0
        for j in range(dts.shape[0]):
            if x / dts[j] <= vmax:
                g += pmf[j]
        return g
    if x == INF:
        return float(fp[fp.shape[0] - 1])
    n = xp.shape[0]
    if x <= xp[0]:
        return float(fp[0])
    if x >= xp[n - 1]:
        return float(fp[n - 1])
    j = 1
    while xp[j] < x:
        j += 1
    # np.interp's formula: slope * (x - xp[j-1]) + fp[j-1]
    slope = (fp[j] - fp[j - 1]) / (xp[j] - xp[j - 1])
    return float(slope * (x - xp[j - 1]) + fp[j - 1])


@njit(cache=True)
def mix_table(s: np.ndarray, xp: np.ndarray, fp: np.ndarray, step: bool, dts: np.ndarray, pmf: np.ndarray,
              vmax: float) -> np.ndarray:
    """G of every entry of a 2-D array."""
    out = np.empty_like(s)
    for a in range(s.shape[0]):
        for b in range(s.shape[1]):
            out[a, b] = mix_eval(s[a, b], xp, fp, step, dts, pmf, vmax)
    return out


@njit(cache=True)
def _bucket(pts: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int, int]:
    """Points sorted into square buckets of side ``cell``: (order, start, count, x0, y0, nx, ny)."""
    P = pts.shape[0]
    x0 = pts[:, 0].min()
    y0 = pts[:, 1].min()
    nx = int((pts[:, 0].max() - x0) / cell) + 1
    ny = int((pts[:, 1].max() - y0) / cell) + 1
    key = np.empty(P, dtype=np.int64)
    for p in range(P):
        key[p] = int((pts[p, 1] - y0) / cell) * nx + int((pts[p, 0] - x0) / cell)
    order = np.argsort(key, kind="mergesort")
    count = np.zeros(nx * ny, dtype=np.int64)
    for p in range(P):
        count[key[p]] += 1
    start = np.zeros(nx * ny, dtype=np.int64)
    acc = 0
    for b in range(nx * ny):
        start[b] = acc
        acc += count[b]
    return order, start, count, x0, y0, nx, ny


@njit(cache=True)
def _pair_table(r: float, n: int, g: float, offx: float, offy: float, cos_t: np.ndarray, sin_t: np.ndarray,
                lo: float, step: float, xp: np.ndarray, fp: np.ndarray, stepmix: bool, dts: np.ndarray,
                pmf: np.ndarray, vmax: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """G(s_c(theta_h)) for every relative vector ``(ix g + offx, iy g + offy)``, |ix|, |iy| <= n.

    Returns (M, j0, j1): M[e, h] and the span [j0[e], j1[e]) of headings where M > 0.
    """
    H = cos_t.shape[0]
    side = 2 * n + 1
    M = np.zeros((side * side, H))
    j0 = np.zeros(side * side, dtype=np.int64)
    j1 = np.zeros(side * side, dtype=np.int64)
    mlo, mhi = _wraps(lo, step, H)
    g0 = mix_eval(0.0, xp, fp, stepmix, dts, pmf, vmax)
    for ix in range(-n, n + 1):
        rx = ix * g + offx
        for iy in range(-n, n + 1):
            ry = iy * g + offy
            e = (ix + n) * side + (iy + n)
            lo_j = H
            hi_j = 0
            if rx * rx + ry * ry <= r * r:
                for h in range(H):
                    M[e, h] = g0
                lo_j, hi_j = 0, H
            else:
                for m in range(mlo, mhi):
                    a0, a1 = _cone_range(rx, ry, r, lo, step, H, m)
                    for h in range(a0, a1):
                        v = _near(rx, ry, r, cos_t[h], sin_t[h])
                        if v == INF:
                            continue
                        mv = mix_eval(v, xp, fp, stepmix, dts, pmf, vmax)
                        if mv > 0.0:
                            M[e, h] = mv
                            lo_j = min(lo_j, h)
                            hi_j = max(hi_j, h + 1)
            j0[e] = lo_j
            j1[e] = max(hi_j, lo_j)
    return M, j0, j1


@njit(cache=True, inline="always")
def _positive_span(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point p, the span ``[Bj0[p], Bj1[p])`` of headings where ``B[p, h] > 0`` (empty: ``H, 0``)."""
    P, H = B.shape
    Bj0 = np.full(P, H, dtype=np.int64)
    Bj1 = np.zeros(P, dtype=np.int64)
    for p in range(P):
        for h in range(H):
            if B[p, h] > 0.0:
                Bj0[p] = min(Bj0[p], h)
                Bj1[p] = h + 1
    return Bj0, Bj1


@njit(cache=True, inline="always")
def _tabulated_term(e: int, p: int, k1: bool, M: np.ndarray, J0: np.ndarray, J1: np.ndarray, cum: np.ndarray,
                    A: np.ndarray, B: np.ndarray, Bj0: np.ndarray, Bj1: np.ndarray) -> float:
    """Sum over headings of ``min(max(G(s_c) - B, 0), A - B)`` for point p, with ``G(s_c)`` the
    tabulated row ``M[e]`` of its relative vector (non-zero on ``[J0[e], J1[e])``)."""
    h0 = J0[e]
    h1 = J1[e]
    tot = 0.0
    if k1:
        # B = 0 outside [Bj0, Bj1): there the term is M itself (prefix sums of M)
        b0 = max(h0, Bj0[p])
        b1 = min(h1, Bj1[p])
        if b1 <= b0:
            tot = cum[e, h1] - cum[e, h0]
        else:
            tot = (cum[e, b0] - cum[e, h0]) + (cum[e, h1] - cum[e, b1])
            for h in range(b0, b1):
                t = M[e, h] - B[p, h]
                tot += t if t > 0.0 else 0.0
    else:
        for h in range(h0, h1):
            t = M[e, h] - B[p, h]
            if t > 0.0:
                lim = A[p, h] - B[p, h]
                tot += t if t < lim else lim
    return tot


@njit(cache=True, fastmath=_REASSOC)
def gain_local(centres: np.ndarray, pts: np.ndarray, w: np.ndarray, A: np.ndarray, B: np.ndarray, r: float,
               R: float, cos_t: np.ndarray, sin_t: np.ndarray, lo: float, step: float, k1: bool,
               lattice: bool, g: float, offx: float, offy: float, xp: np.ndarray, fp: np.ndarray,
               stepmix: bool, dts: np.ndarray, pmf: np.ndarray, vmax: float) -> np.ndarray:
    """L(c) of eq. (20) for every centre c (see :func:`agents.coverage.detection_gain`).

    ``B[p, h] = G(s_(k)^{-i})`` and ``A[p, h] = G(s_(k-1)^{-i})`` (unused for k = 1): since
    G is non-increasing, ``G(min(max(s_c, a), b)) - G(b) = min(max(G(s_c) - B, 0), A - B)``,
    and headings outside the candidate's cone (``s_c = inf``, ``G = 0``) add nothing.

    ``lattice``: every relative vector centre - point is ``(ix g + offx, iy g + offy)`` (cells
    and f_p on one grid), so ``G(s_c)`` is tabulated once per vector instead of per pair.
    """
    C = centres.shape[0]
    H = cos_t.shape[0]
    out = np.zeros(C)
    if pts.shape[0] == 0:
        return out
    cell = 0.5 * R  # buckets of R / 2: the 5 x 5 around a centre hold its disk of radius R
    order, start, count, x0, y0, nx, ny = _bucket(pts, cell)
    R2 = (R + 1e-9) * (R + 1e-9)
    n = int(math.ceil(R / g)) + 2 if lattice else 0
    side = 2 * n + 1
    if lattice:
        M, J0, J1 = _pair_table(r, n, g, offx, offy, cos_t, sin_t, lo, step, xp, fp, stepmix, dts, pmf, vmax)
    else:
        M, J0, J1 = np.zeros((1, H)), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
    cum = np.zeros((M.shape[0], H + 1))
    if lattice and k1:
        for e in range(M.shape[0]):
            for h in range(J0[e], J1[e]):
                cum[e, h + 1] = cum[e, h] + M[e, h]
            for h in range(J1[e], H):
                cum[e, h + 1] = cum[e, h]
    Bj0, Bj1 = _positive_span(B)
    row = np.zeros(H)
    mlo, mhi = _wraps(lo, step, H)
    g0 = mix_eval(0.0, xp, fp, stepmix, dts, pmf, vmax)
    for c in range(C):
        cx = centres[c, 0]
        cy = centres[c, 1]
        bx = int(math.floor((cx - x0) / cell))
        by = int(math.floor((cy - y0) / cell))
        acc = 0.0
        for yy in range(max(by - 2, 0), min(by + 3, ny)):
            # the bucket rows and columns that can hold a point within R of the centre
            dy = max(0.0, max(y0 + yy * cell - cy, cy - (y0 + (yy + 1) * cell)))
            for xx in range(max(bx - 2, 0), min(bx + 3, nx)):
                dx = max(0.0, max(x0 + xx * cell - cx, cx - (x0 + (xx + 1) * cell)))
                if dx * dx + dy * dy > R2:
                    continue
                b = yy * nx + xx
                for q in range(start[b], start[b] + count[b]):
                    p = order[q]
                    rx = cx - pts[p, 0]
                    ry = cy - pts[p, 1]
                    if rx * rx + ry * ry > R2:
                        continue
                    tot = 0.0
                    if lattice:
                        e = ((int(math.floor((rx - offx) / g + 0.5)) + n) * side
                             + int(math.floor((ry - offy) / g + 0.5)) + n)
                        tot = _tabulated_term(e, p, k1, M, J0, J1, cum, A, B, Bj0, Bj1)
                    else:  # this pair's G(s_c) over its cone
                        h0, h1 = H, 0
                        if rx * rx + ry * ry <= r * r:
                            row[:] = g0
                            h0, h1 = 0, H
                        else:
                            alpha, bearing = (0.0, 0.0) if step == 0.0 else _cone_base(rx, ry, r)
                            for m in range(mlo, mhi):  # the span of every wrap of the cone
                                a0, a1 = _cone_span(alpha, bearing, lo, step, H, m)
                                if a1 > a0:
                                    h0, h1 = min(h0, a0), max(h1, a1)
                            for h in range(h0, h1):
                                row[h] = 0.0
                            for m in range(mlo, mhi):
                                a0, a1 = _cone_span(alpha, bearing, lo, step, H, m)
                                for h in range(a0, a1):
                                    v = _near(rx, ry, r, cos_t[h], sin_t[h])
                                    row[h] = 0.0 if v == INF else mix_eval(v, xp, fp, stepmix, dts, pmf, vmax)
                        for h in range(h0, h1):
                            t = row[h] - B[p, h]
                            if t > 0.0:
                                if k1:
                                    tot += t
                                else:
                                    lim = A[p, h] - B[p, h]
                                    tot += t if t < lim else lim
                    acc += w[p] * (tot / H)
        out[c] = acc
    return out


@njit(cache=True, fastmath=_REASSOC)
def gain_lattice(centres: np.ndarray, pts: np.ndarray, w: np.ndarray, A: np.ndarray, B: np.ndarray, r: float,
                 R: float, cos_t: np.ndarray, sin_t: np.ndarray, lo: float, step: float, k1: bool, g: float,
                 offx: float, offy: float, xp: np.ndarray, fp: np.ndarray, stepmix: bool, dts: np.ndarray,
                 pmf: np.ndarray, vmax: float) -> np.ndarray:
    """:func:`gain_local` when every centre - point vector is ``(ix g + offx, iy g + offy)``.

    ``G(s_c)`` is tabulated once per relative vector; each centre then visits only the
    vectors whose cone meets the heading range within reach (``M > 0`` somewhere), and finds
    the point at the other end through a lattice map of the points (no distance tests).
    """
    C = centres.shape[0]
    H = cos_t.shape[0]
    P = pts.shape[0]
    out = np.zeros(C)
    if P == 0:
        return out
    px0 = pts[:, 0].min()
    py0 = pts[:, 1].min()
    pi_ = np.empty(P, dtype=np.int64)
    pj_ = np.empty(P, dtype=np.int64)
    for p in range(P):
        pi_[p] = int(math.floor((pts[p, 0] - px0) / g + 0.5))
        pj_[p] = int(math.floor((pts[p, 1] - py0) / g + 0.5))
    nxp = pi_.max() + 1
    nyp = pj_.max() + 1
    pmap = np.full(nxp * nyp, -1, dtype=np.int64)
    for p in range(P):
        pmap[pi_[p] * nyp + pj_[p]] = p
    n = int(math.ceil(R / g)) + 2
    side = 2 * n + 1
    M, J0, J1 = _pair_table(r, n, g, offx, offy, cos_t, sin_t, lo, step, xp, fp, stepmix, dts, pmf, vmax)
    R2 = (R + 1e-9) * (R + 1e-9)
    ne = 0
    ent = np.empty(side * side, dtype=np.int64)
    for e in range(side * side):
        ex = e // side - n
        ey = e % side - n
        rx = ex * g + offx
        ry = ey * g + offy
        if J1[e] > J0[e] and rx * rx + ry * ry <= R2:
            ent[ne] = e
            ne += 1
    cum = np.zeros((side * side, H + 1))
    if k1:
        for q in range(ne):
            e = ent[q]
            for h in range(H):
                cum[e, h + 1] = cum[e, h] + M[e, h]
    Bj0, Bj1 = _positive_span(B)
    for c in range(C):
        ci = int(math.floor((centres[c, 0] - px0 - offx) / g + 0.5))
        cj = int(math.floor((centres[c, 1] - py0 - offy) / g + 0.5))
        acc = 0.0
        for q in range(ne):
            e = ent[q]
            a = ci - (e // side - n)
            b = cj - (e % side - n)
            if a < 0 or a >= nxp or b < 0 or b >= nyp:
                continue
            p = pmap[a * nyp + b]
            if p < 0:
                continue
            tot = _tabulated_term(e, p, k1, M, J0, J1, cum, A, B, Bj0, Bj1)
            acc += w[p] * (tot / H)
        out[c] = acc
    return out


@njit(cache=True, fastmath=_REASSOC)
def walk_table(r: float, n: int, g: float, offx: float, offy: float, cos_t: np.ndarray, sin_t: np.ndarray,
               lo: float, step: float, xp: np.ndarray, fp: np.ndarray, stepmix: bool, dts: np.ndarray,
               pmf: np.ndarray, vmax: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """The candidate's tabulated cone for :func:`gain_scatter`: (M, J0, J1, cum, peak, rowmax).

    M, J0, J1 of :func:`_pair_table`; ``cum[e, h]`` the prefix sums of ``M[e]`` (as
    :func:`gain_lattice` builds them); ``rowmax[e]`` the largest ``M[e, h]``; ``peak[e]`` the
    first heading of that maximum when the row, as stored, is non-decreasing up to it and
    non-increasing after it on ``[J0, J1)`` (one cone that does not wrap: ``s_c`` grows with the
    angle from the bearing), else -1. A pure function of its arguments (the caller memoises it).
    """
    M, J0, J1 = _pair_table(r, n, g, offx, offy, cos_t, sin_t, lo, step, xp, fp, stepmix, dts, pmf, vmax)
    E, H = M.shape
    cum = np.zeros((E, H + 1))
    peak = np.full(E, -1, dtype=np.int64)
    rowmax = np.zeros(E)
    for e in range(E):
        for h in range(H):
            cum[e, h + 1] = cum[e, h] + M[e, h]
        if J1[e] <= J0[e]:
            continue
        top = J0[e]
        for h in range(J0[e], J1[e]):
            if M[e, h] > M[e, top]:
                top = h
        rowmax[e] = M[e, top]
        ok = True
        for h in range(J0[e] + 1, top + 1):
            if M[e, h] < M[e, h - 1]:
                ok = False
        for h in range(top + 1, J1[e]):
            if M[e, h] > M[e, h - 1]:
                ok = False
        if ok:
            peak[e] = top
    return M, J0, J1, cum, peak, rowmax


@njit(cache=True, inline="always")
def _row_max(e: int, b0: int, b1: int, M: np.ndarray, peak: np.ndarray, rowmax: np.ndarray) -> float:
    """An upper bound of ``M[e, b0:b1]`` (its maximum when the row is unimodal, see :func:`walk_table`)."""
    t = peak[e]
    if t < 0:
        return float(rowmax[e])
    if t < b0:
        return float(M[e, b0])
    if t >= b1:
        return float(M[e, b1 - 1])
    return float(M[e, t])


@njit(cache=True, fastmath=False)
def _k1_term(cum: np.ndarray, M: np.ndarray, B: np.ndarray, e: int, p: int, h0: int, h1: int, b0: int, b1: int,
             skip: bool) -> float:
    """:func:`_tabulated_term` for k = 1 (row e of cum and M, row p of B, ``[b0, b1)`` the headings
    where B > 0 within the row's span ``[h0, h1)``), computed in a fixed
    order: the order LLVM gave that function's inlined loop (fastmath reassociation, 4 lanes
    interleaved 4 times) on this project's machines, so that :func:`gain_scatter` gives the
    per-candidate walks' results bit for bit. The order written here is the order computed
    (``fastmath=False`` set explicitly: numba compiles a callee that leaves fastmath unset with its
    caller's flags). ``skip``: every term of the heading loop is 0. :func:`gain_scatter` has this
    body written out (a call costs the arrays' reference counts in its hot loop); this function is
    the order's one statement, tested against a plain sum, and the kernel against the old walks.

    The prefix sums' part is ``(cum[e, b0] + cum[e, h1]) - (cum[e, h0] + cum[e, b1])`` (that is how the
    reassociation groups it). Then from ``h = b0``: blocks of 16 terms into 16 partial sums
    (term ``16 b + 4 u + l`` into sum ``4 u + l``, the prefix part the starting value of sum 0),
    reduced as ``r_l = (s_l + s_(4+l)) + (s_(8+l) + s_(12+l))`` and ``(r_0 + r_2) + (r_1 + r_3)``;
    then blocks of 4 into 4 sums (the total so far the starting value of sum 0), reduced as
    ``(e_0 + e_2) + (e_1 + e_3)``; then one term at a time.
    """
    if b1 <= b0:
        return float(cum[e, h1] - cum[e, h0])
    x = (cum[e, b0] + cum[e, h1]) - (cum[e, h0] + cum[e, b1])
    if skip:
        return float(x)
    h = b0
    n = b1 - b0
    tot = x
    if n >= 16:
        s0 = x
        s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = s11 = s12 = s13 = s14 = s15 = 0.0
        for _ in range(n // 16):
            t = M[e, h + 0] - B[p, h + 0]
            s0 += t if t > 0.0 else 0.0
            t = M[e, h + 1] - B[p, h + 1]
            s1 += t if t > 0.0 else 0.0
            t = M[e, h + 2] - B[p, h + 2]
            s2 += t if t > 0.0 else 0.0
            t = M[e, h + 3] - B[p, h + 3]
            s3 += t if t > 0.0 else 0.0
            t = M[e, h + 4] - B[p, h + 4]
            s4 += t if t > 0.0 else 0.0
            t = M[e, h + 5] - B[p, h + 5]
            s5 += t if t > 0.0 else 0.0
            t = M[e, h + 6] - B[p, h + 6]
            s6 += t if t > 0.0 else 0.0
            t = M[e, h + 7] - B[p, h + 7]
            s7 += t if t > 0.0 else 0.0
            t = M[e, h + 8] - B[p, h + 8]
            s8 += t if t > 0.0 else 0.0
            t = M[e, h + 9] - B[p, h + 9]
            s9 += t if t > 0.0 else 0.0
            t = M[e, h + 10] - B[p, h + 10]
            s10 += t if t > 0.0 else 0.0
            t = M[e, h + 11] - B[p, h + 11]
            s11 += t if t > 0.0 else 0.0
            t = M[e, h + 12] - B[p, h + 12]
            s12 += t if t > 0.0 else 0.0
            t = M[e, h + 13] - B[p, h + 13]
            s13 += t if t > 0.0 else 0.0
            t = M[e, h + 14] - B[p, h + 14]
            s14 += t if t > 0.0 else 0.0
            t = M[e, h + 15] - B[p, h + 15]
            s15 += t if t > 0.0 else 0.0
            h += 16
        r0 = (s0 + s4) + (s8 + s12)
        r1 = (s1 + s5) + (s9 + s13)
        r2 = (s2 + s6) + (s10 + s14)
        r3 = (s3 + s7) + (s11 + s15)
        tot = (r0 + r2) + (r1 + r3)
    left = b1 - h
    if left >= 4:
        e0 = tot
        e1 = e2 = e3 = 0.0
        for _ in range(left // 4):
            t = M[e, h] - B[p, h]
            e0 += t if t > 0.0 else 0.0
            t = M[e, h + 1] - B[p, h + 1]
            e1 += t if t > 0.0 else 0.0
            t = M[e, h + 2] - B[p, h + 2]
            e2 += t if t > 0.0 else 0.0
            t = M[e, h + 3] - B[p, h + 3]
            e3 += t if t > 0.0 else 0.0
            h += 4
        tot = (e0 + e2) + (e1 + e3)
    while h < b1:
        t = M[e, h] - B[p, h]
        tot += t if t > 0.0 else 0.0
        h += 1
    return float(tot)


@njit(cache=True, fastmath={"contract"})
def gain_scatter(centres: np.ndarray, pts: np.ndarray, w: np.ndarray, B: np.ndarray, R: float, g: float,
                 offx: float, offy: float, n: int, M: np.ndarray, J0: np.ndarray, J1: np.ndarray, cum: np.ndarray,
                 peak: np.ndarray, rowmax: np.ndarray, dense: bool, cmap: np.ndarray, ci0: int, cj0: int,
                 cnj: int) -> np.ndarray:
    """L(c) of eq. (20) for k = 1 on the lattice, walked from the points: each point visits the
    tabulated vectors around it and adds its term to the candidate at the other end.

    The same sums as the per-candidate walks, in the same order for every candidate, so the
    same floating-point results: ``dense`` (f_p on the cell lattice) gives :func:`gain_lattice`
    (vectors of the lattice within R, one point per lattice node, the last; each candidate sums
    in increasing vector index, so the points go by decreasing lattice index); not ``dense``
    gives :func:`gain_local` with ``lattice`` (every point within R by its own distance test,
    in :func:`_bucket` order); each pair's heading sum is :func:`_k1_term` (written out), in the
    order those kernels' vectorised loop sums. What it saves: no bucket scan or distance test per candidate,
    no gathers in the heading loop, the point's row of B stays in cache while the table streams
    by, and a pair whose candidate cone cannot beat the others (``max M[e] <= min B[p]`` over
    the headings where B > 0: a range-minimum table of B per point, the unimodal rows of the
    table) skips its heading loop, every term of which is 0. Zero-weight points add exactly 0
    and are skipped. The fastmath flags of the reference kernels (the same code around the
    heading sums compiles to the same arithmetic).

    ``cmap`` maps the candidates' lattice nodes (``ci - ci0``, ``cj - cj0``, ``cnj`` columns;
    ``ci = round((x - min_p x - offx) / g)``) to candidate indices, -1 for none: a candidate
    that is not in it (another one shares its node) is left at 0, for the caller to copy.
    """
    C = centres.shape[0]
    P = pts.shape[0]
    H = B.shape[1]
    out = np.zeros(C)
    if P == 0:
        return out
    side = 2 * n + 1
    cni = cmap.shape[0] // cnj
    px0 = pts[:, 0].min()
    py0 = pts[:, 1].min()
    pi_ = np.empty(P, dtype=np.int64)
    pj_ = np.empty(P, dtype=np.int64)
    for p in range(P):
        pi_[p] = int(math.floor((pts[p, 0] - px0) / g + 0.5))
        pj_[p] = int(math.floor((pts[p, 1] - py0) / g + 0.5))
    R2 = (R + 1e-9) * (R + 1e-9)
    # the vectors: with a row, within R (dense: the lattice test of gain_lattice; else a slack,
    # the pair's own distance test decides)
    lim2 = R2 if dense else (R + 1e-6) * (R + 1e-6)
    ne = 0
    ent = np.empty(side * side, dtype=np.int64)
    vx = np.empty(side * side, dtype=np.int64)
    vy = np.empty(side * side, dtype=np.int64)
    for e in range(side * side):
        ex = e // side - n
        ey = e % side - n
        rx = ex * g + offx
        ry = ey * g + offy
        if J1[e] > J0[e] and rx * rx + ry * ry <= lim2:
            ent[ne] = e
            vx[ne] = ex
            vy[ne] = ey
            ne += 1
    # the points, in the order each candidate sums them
    if dense:
        nyp = pj_.max() + 1
        key = np.empty(P, dtype=np.int64)
        for p in range(P):
            key[p] = pi_[p] * nyp + pj_[p]
        nkey = pi_.max() * nyp + nyp
        last = np.full(nkey, -1, dtype=np.int64)
        for p in range(P):
            last[key[p]] = p  # gain_lattice's map keeps the last point of a node
        order = np.empty(P, dtype=np.int64)
        m = 0
        for kk in range(nkey - 1, -1, -1):
            if last[kk] >= 0:
                order[m] = last[kk]
                m += 1
        order = order[:m]
    else:
        order = _bucket(pts, 0.5 * R)[0]
    Bj0, Bj1 = _positive_span(B)
    # range-minimum table of one B row: lev[l, h] = min B[p, h : h + 2^l]
    L = 1
    while (1 << L) <= H:
        L += 1
    lev = np.empty((L, H))
    lg = np.zeros(H + 1, dtype=np.int64)
    for x in range(2, H + 1):
        lg[x] = lg[x // 2] + 1
    for q in range(order.shape[0]):
        p = order[q]
        wp = w[p]
        if wp == 0.0:
            continue
        for h in range(H):
            lev[0, h] = B[p, h]
        for lv in range(1, L):
            half = 1 << (lv - 1)
            for h in range(H - (1 << lv) + 1):
                a0 = lev[lv - 1, h]
                a1 = lev[lv - 1, h + half]
                lev[lv, h] = a0 if a0 < a1 else a1
        pi = pi_[p]
        pj = pj_[p]
        bj0 = Bj0[p]
        bj1 = Bj1[p]
        for v in range(ne):
            a = pi + vx[v] - ci0
            b = pj + vy[v] - cj0
            if a < 0 or a >= cni or b < 0 or b >= cnj:
                continue
            c = cmap[a * cnj + b]
            if c < 0:
                continue
            if not dense:
                rx = centres[c, 0] - pts[p, 0]
                ry = centres[c, 1] - pts[p, 1]
                if rx * rx + ry * ry > R2:
                    continue
            e = ent[v]
            h0 = J0[e]
            h1 = J1[e]
            b0 = max(h0, bj0)  # B = 0 outside [bj0, bj1): there the term is M itself (prefix sums)
            b1 = min(h1, bj1)
            skip = False
            if b1 > b0:
                lv = lg[b1 - b0]
                m0 = lev[lv, b0]
                m1 = lev[lv, b1 - (1 << lv)]
                # an upper bound of M[e, b0:b1] (_row_max, written out)
                top = peak[e]
                if top < 0:
                    mx = rowmax[e]
                elif top < b0:
                    mx = M[e, b0]
                elif top >= b1:
                    mx = M[e, b1 - 1]
                else:
                    mx = M[e, top]
                skip = mx <= (m0 if m0 < m1 else m1)
            # _k1_term, written out (a call costs the reference counts of its arrays)
            if b1 <= b0:
                tot = cum[e, h1] - cum[e, h0]
            elif skip:
                tot = (cum[e, b0] + cum[e, h1]) - (cum[e, h0] + cum[e, b1])
            else:
                x = (cum[e, b0] + cum[e, h1]) - (cum[e, h0] + cum[e, b1])
                h = b0 if b0 > 0 else 0  # (b0 >= 0: tells the compiler the indices below are not negative)
                n = b1 - b0
                tot = x
                if n >= 16:
                    s0 = x
                    s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = s11 = s12 = s13 = s14 = s15 = 0.0
                    for _ in range(n // 16):
                        t = M[e, h + 0] - B[p, h + 0]
                        s0 += t if t > 0.0 else 0.0
                        t = M[e, h + 1] - B[p, h + 1]
                        s1 += t if t > 0.0 else 0.0
                        t = M[e, h + 2] - B[p, h + 2]
                        s2 += t if t > 0.0 else 0.0
                        t = M[e, h + 3] - B[p, h + 3]
                        s3 += t if t > 0.0 else 0.0
                        t = M[e, h + 4] - B[p, h + 4]
                        s4 += t if t > 0.0 else 0.0
                        t = M[e, h + 5] - B[p, h + 5]
                        s5 += t if t > 0.0 else 0.0
                        t = M[e, h + 6] - B[p, h + 6]
                        s6 += t if t > 0.0 else 0.0
                        t = M[e, h + 7] - B[p, h + 7]
                        s7 += t if t > 0.0 else 0.0
                        t = M[e, h + 8] - B[p, h + 8]
                        s8 += t if t > 0.0 else 0.0
                        t = M[e, h + 9] - B[p, h + 9]
                        s9 += t if t > 0.0 else 0.0
                        t = M[e, h + 10] - B[p, h + 10]
                        s10 += t if t > 0.0 else 0.0
                        t = M[e, h + 11] - B[p, h + 11]
                        s11 += t if t > 0.0 else 0.0
                        t = M[e, h + 12] - B[p, h + 12]
                        s12 += t if t > 0.0 else 0.0
                        t = M[e, h + 13] - B[p, h + 13]
                        s13 += t if t > 0.0 else 0.0
                        t = M[e, h + 14] - B[p, h + 14]
                        s14 += t if t > 0.0 else 0.0
                        t = M[e, h + 15] - B[p, h + 15]
                        s15 += t if t > 0.0 else 0.0
                        h += 16
                    r0 = (s0 + s4) + (s8 + s12)
                    r1 = (s1 + s5) + (s9 + s13)
                    r2 = (s2 + s6) + (s10 + s14)
                    r3 = (s3 + s7) + (s11 + s15)
                    tot = (r0 + r2) + (r1 + r3)
                left = b1 - h
                if left >= 4:
                    e0 = tot
                    e1 = e2 = e3 = 0.0
                    for _ in range(left // 4):
                        t = M[e, h] - B[p, h]
                        e0 += t if t > 0.0 else 0.0
                        t = M[e, h + 1] - B[p, h + 1]
                        e1 += t if t > 0.0 else 0.0
                        t = M[e, h + 2] - B[p, h + 2]
                        e2 += t if t > 0.0 else 0.0
                        t = M[e, h + 3] - B[p, h + 3]
                        e3 += t if t > 0.0 else 0.0
                        h += 4
                    tot = (e0 + e2) + (e1 + e3)
                while h < b1:
                    t = M[e, h] - B[p, h]
                    tot += t if t > 0.0 else 0.0
                    h += 1
            out[c] += (wp * tot) / H  # the reference kernels' w * (tot / H), as their fastmath computes it
    return out


# --------------------------------------------------------------------------- edge-aware quadrature
# Gauss-Legendre nodes and weights on [0, 1] (6 points)
_GL_X = np.array([0.033765242898423975, 0.16939530676686776, 0.38069040695840156,
                  0.6193095930415985, 0.8306046932331322, 0.966234757101576])
_GL_W = np.array([0.08566224618958517, 0.18038078652406933, 0.23395696800111134,
                  0.23395696800111134, 0.18038078652406933, 0.08566224618958517])


@njit(cache=True)
def _add_angle(buf: np.ndarray, n: int, a: float, lo: float, hi: float) -> int:
    """Append every a + 2 pi m inside (lo, hi) to buf[n:]; returns the new length."""
    two_pi = 2.0 * math.pi
    m = math.floor((lo - a) / two_pi)
    x = a + m * two_pi
    while x < hi:
        if x > lo:
            buf[n] = x
            n += 1
        x += two_pi
    return n


@njit(cache=True, inline="always")
def _kth_smallest_near(svals: np.ndarray, sen: np.ndarray, idx: np.ndarray, nr: int, n_in: int, k: int,
                       px: float, py: float, c: float, s: float) -> float:
    """The k-th smallest ``s_i`` at heading (c, s): ``n_in`` sensors already contain the point
    (``s = 0``, ``n_in < k``), the ``nr`` in ``idx`` are scored by :func:`_near` (insertion into
    the k smallest, ``svals`` scratch of length k)."""
    for j in range(k):
        svals[j] = INF
    for j in range(n_in):
        svals[j] = 0.0
    for q in range(nr):
        i = idx[q]
        v = _near(sen[i, 0] - px, sen[i, 1] - py, sen[i, 2], c, s)
        if v < svals[k - 1]:
            j = k - 1
            while j > 0 and svals[j - 1] > v:
                svals[j] = svals[j - 1]
                j -= 1
            svals[j] = v
    return float(svals[k - 1])


@njit(cache=True)
def leg_probability_edges(pts: np.ndarray, sen: np.ndarray, lo: float, hi: float, vmin: float, vmax: float,
                          T: float, k: int, max_width: float) -> np.ndarray:
    """P(leg enters >= k disks) with a composite Gauss rule whose breakpoints are the integrand's kinks.

    Breakpoints per reachable sensor: the cone edges ``bearing +- alpha`` (eq. 7), where the
    integrand jumps, and the headings where ``s_i(theta) = v_min T`` or ``v_max T``
    (``cos phi = (d^2 + s^2 - r^2) / (2 d s)``), where ``F(s_i / T)`` has a kink or (equal
    speeds) a jump. Between breakpoints the integrand is smooth except where two sensors'
    ``s_i`` cross (a kink of the order statistic); 6 Gauss-Legendre nodes per piece, pieces at
    most ``max_width`` wide.
    """
    P = pts.shape[0]
    N = sen.shape[0]
    out = np.zeros(P)
    width = hi - lo
    reach = vmax * T
    idx = np.empty(N, dtype=np.int64)
    buf = np.empty(6 * N * 4 + 4)
    svals = np.empty(k)
    for p in range(P):
        px = pts[p, 0]
        py = pts[p, 1]
        nr = 0
        n_in = 0
        for i in range(N):
            rx = sen[i, 0] - px
            ry = sen[i, 1] - py
            d = math.sqrt(rx * rx + ry * ry)
            if d - sen[i, 2] > reach:
                continue
            if d <= sen[i, 2]:
                n_in += 1
                continue
            idx[nr] = i
            nr += 1
        if n_in >= k:
            out[p] = _f_speed(0.0, vmin, vmax)
            continue
        if nr + n_in < k:
            continue
        if width == 0.0:
            c = math.cos(lo)
            s = math.sin(lo)
            out[p] = _f_speed(_kth_smallest_near(svals, sen, idx, nr, n_in, k, px, py, c, s) / T, vmin, vmax)
            continue
        nb = 0
        buf[nb] = lo
        nb += 1
        buf[nb] = hi
        nb += 1
        for q in range(nr):
            i = idx[q]
            rx = sen[i, 0] - px
            ry = sen[i, 1] - py
            r = sen[i, 2]
            d = math.sqrt(rx * rx + ry * ry)
            bearing = math.atan2(ry, rx)
            alpha = math.asin(min(r / d, 1.0))
            nb = _add_angle(buf, nb, bearing + alpha, lo, hi)
            nb = _add_angle(buf, nb, bearing - alpha, lo, hi)
            tang = math.sqrt(max(d * d - r * r, 0.0))
            for sv in (vmin * T, vmax * T):
                if d - r < sv < tang:
                    phi = math.acos(min(max((d * d + sv * sv - r * r) / (2.0 * d * sv), -1.0), 1.0))
                    nb = _add_angle(buf, nb, bearing + phi, lo, hi)
                    nb = _add_angle(buf, nb, bearing - phi, lo, hi)
        br = np.sort(buf[:nb])
        total = 0.0
        for b in range(nb - 1):
            a0 = br[b]
            span = br[b + 1] - a0
            if span <= 0.0:
                continue
            # cone membership only changes at breakpoints: a piece that fewer than k cones
            # cover (tested at its middle) contributes nothing
            mid = a0 + 0.5 * span
            cm = math.cos(mid)
            sm = math.sin(mid)
            covered = n_in
            for q in range(nr):
                i = idx[q]
                rx = sen[i, 0] - px
                ry = sen[i, 1] - py
                perp = rx * sm - ry * cm
                if rx * cm + ry * sm > 0.0 and perp * perp <= sen[i, 2] * sen[i, 2]:
                    covered += 1
            if covered < k:
                continue
            pieces = int(math.ceil(span / max_width))
            hstep = span / pieces
            for piece in range(pieces):
                base = a0 + piece * hstep
                for g in range(6):
                    th = base + _GL_X[g] * hstep
                    c = math.cos(th)
                    s = math.sin(th)
                    sk = _kth_smallest_near(svals, sen, idx, nr, n_in, k, px, py, c, s)
                    if sk < INF:
                        total += _GL_W[g] * hstep * _f_speed(sk / T, vmin, vmax)
        out[p] = total / width
    return out


@njit(cache=True)
def detection_sum(pts: np.ndarray, w: np.ndarray, sen: np.ndarray, cos_t: np.ndarray, sin_t: np.ndarray,
                  reach: float, k: int, lo: float, step: float, xp: np.ndarray, fp: np.ndarray, stepmix: bool,
                  dts: np.ndarray, pmf: np.ndarray, vmax: float) -> float:
    """eq. (19) on the midpoint grid: sum_p w_p mean_h G(s_(k)(theta_h)), G the mixture over f_t."""
    sk = kth_near(pts, sen, cos_t, sin_t, reach, k, lo, step)
    H = cos_t.shape[0]
    total = 0.0
    for p in range(pts.shape[0]):
        acc = 0.0
        for h in range(H):
            v = sk[p, k - 1, h]
            if v < INF:
                acc += mix_eval(v, xp, fp, stepmix, dts, pmf, vmax)
        total += w[p] * (acc / H)
    return total


@njit(cache=True)
def point_sums(pts: np.ndarray, sen: np.ndarray, cos_t: np.ndarray, sin_t: np.ndarray, reach: float, k: int,
               lo: float, step: float, xp: np.ndarray, fp: np.ndarray, stepmix: bool, dts: np.ndarray,
               pmf: np.ndarray, vmax: float) -> np.ndarray:
    """Per point, the heading sum of :func:`detection_sum`: ``sum_h G(s_(k)(theta_h))`` (finite s), in its order."""
    sk = kth_near(pts, sen, cos_t, sin_t, reach, k, lo, step)
    H = cos_t.shape[0]
    out = np.empty(pts.shape[0])
    for p in range(pts.shape[0]):
        acc = 0.0
        for h in range(H):
            v = sk[p, k - 1, h]
            if v < INF:
                acc += mix_eval(v, xp, fp, stepmix, dts, pmf, vmax)
        out[p] = acc
    return out


@njit(cache=True)
def weighted_mean(w: np.ndarray, sums: np.ndarray, H: int) -> float:
    """``sum_p w_p (sums_p / H)`` in point order: :func:`detection_sum` from :func:`point_sums`."""
    total = 0.0
    for p in range(w.shape[0]):
        total += w[p] * (sums[p] / H)
    return total


@njit(cache=True)
def in_reach(pts: np.ndarray, sen: np.ndarray, reach: float) -> np.ndarray:
    """Mask of the points that some sensor reaches as :func:`kth_near` decides it (it is not the case
    that ``||c - p|| - r > reach``)."""
    out = np.zeros(pts.shape[0], dtype=np.bool_)
    for p in range(pts.shape[0]):
        for i in range(sen.shape[0]):
            rx = sen[i, 0] - pts[p, 0]
            ry = sen[i, 1] - pts[p, 1]
            if not (math.sqrt(rx * rx + ry * ry) - sen[i, 2] > reach):
                out[p] = True
                break
    return out


@njit(cache=True)
def within(pts: np.ndarray, centres: np.ndarray, R: float) -> np.ndarray:
    """Mask of the points within R (+1e-9) of some centre."""
    P = pts.shape[0]
    out = np.zeros(P, dtype=np.bool_)
    if centres.shape[0] == 0 or P == 0:
        return out
    order, start, count, x0, y0, nx, ny = _bucket(centres, R)
    R2 = (R + 1e-9) * (R + 1e-9)
    for p in range(P):
        px = pts[p, 0]
        py = pts[p, 1]
        bx = int(math.floor((px - x0) / R))
        by = int(math.floor((py - y0) / R))
        found = False
        for yy in range(max(by - 1, 0), min(by + 2, ny)):
            if found:
                break
            for xx in range(max(bx - 1, 0), min(bx + 2, nx)):
                if found:
                    break
                b = yy * nx + xx
                for q in range(start[b], start[b] + count[b]):
                    c = order[q]
                    dx = centres[c, 0] - px
                    dy = centres[c, 1] - py
                    if dx * dx + dy * dy <= R2:
                        found = True
                        break
        out[p] = found
    return out
