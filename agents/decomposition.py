"""Uniform cell decomposition, connectivity graph and C-targets (Defs 6-8, 10; Prop 1; eq. 21).

One :class:`Decomposition` is built per sensor: its platform, FOV radius and obstacle
rule (a UGV avoids obstacles, a UAV flies over them) give it its own graph ``G_i``.
Only the labels (``P_R``, eq. 21) change from one game round to the next, so the
geometry (cells, C-obstacles, arcs) is computed once.

Conventions: AOI frame x east, y north, metres, origin at the south-west corner; the
AOI is ``[0, L]^2``. Cells are indexed row-major from the south-west corner:
``k = row * n_side + col`` with ``row`` the y index and ``col`` the x index.

C-obstacles
-----------
The paper's platforms ``A_i`` are convex polygons that translate *and rotate*. The
exact C-obstacle is 3-D (x, y, theta); since the unicycle may take any heading while
it follows a channel, we use the union over all orientations of the Minkowski sum
``O (+) (-A(theta))``, which is exactly ``O (+) disk(R)`` with ``R`` the circumradius of
``A`` about its reference point (the body-frame origin). Shapely's buffer polygon is
inscribed in the true disk sum, so we buffer by ``R / cos(pi / (4 quad_segs))`` to get
a polygon that *contains* the disk sum (conservative by at most ~0.5 % of R).

Free cells
----------
A cell is free when its closed square does not intersect any C-obstacle (Defs 6-7:
``kappa subset C_free``) and, for a platform with a polygon, its centroid is at least
``R`` from the AOI boundary. The boundary rule tests the centroid rather than the whole
square because the platform only ever sits on the segments joining the centroids of
adjacent free cells (that is how channels are mapped to waypoints), and those
segments stay in the convex set ``[R, L - R]^2`` whenever their endpoints do; testing
the whole square would remove the outer ring of cells for any ``R > 0``.
A UAV (``platform_polygon=None``) has no C-obstacles and every cell is free.

Arc lengths, eq. (5)
--------------------
``d(k_l, k_i) = max ||A(q_l) - A(q_i)||`` over corresponding points of the platform.
For a rigid platform that translates from one centroid to the other with a fixed
orientation every point moves by the same vector, so ``d`` equals the centroid
distance (``cell_m`` on the 4-neighbour grid).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import ArrayLike
from shapely.geometry import Polygon

if TYPE_CHECKING:
    import networkx as nx

__all__ = [
    "Decomposition",
    "c_target",
    "observation_labels",
    "polyline_length_m",
]

_QUAD_SEGS = 8
# a buffer polygon with quad_segs q is inscribed in the true disk; scale to circumscribe
_CIRCUMSCRIBE = 1.0 / math.cos(math.pi / (4 * _QUAD_SEGS))


def _as_polygons(obstacles: Sequence[np.ndarray] | None) -> list[Polygon]:
    polys = []
    for j, verts in enumerate(obstacles or ()):
        arr = np.asarray(verts, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
            raise ValueError(f"obstacles[{j}]: expected a (V>=3, 2) array of vertices, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"obstacles[{j}]: vertices must be finite")
        polys.append(shapely.polygons(arr))
    return polys


def polyline_length_m(points: np.ndarray) -> float:
    """Length of the polyline through ``points`` (W, 2), in metres (0 for W < 2)."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


@dataclass(frozen=True)
class _Csr:
    """Directed adjacency in compressed sparse rows: the arcs out of node k are
    ``nbr[indptr[k]:indptr[k+1]]`` with undirected arc ids ``arc[...]``."""

    indptr: np.ndarray
    nbr: np.ndarray
    arc: np.ndarray


class Decomposition:
    """Uniform square cell decomposition of the AOI for one sensor (Defs 6-8).

    Parameters
    ----------
    aoi_size_m : float
        Side ``L`` of the square AOI ``[0, L]^2``.
    cell_m : float
        Requested cell side. The AOI is split into ``n_side = ceil(L / cell_m)`` cells
        per side, so the actual side ``self.cell_m = L / n_side`` is at most the request.
    obstacles : sequence of (V, 2) arrays
        Convex obstacle polygons (CCW vertices) in the AOI frame.
    platform_polygon : (V, 2) array or None
        Platform ``A_i`` in its body frame (reference point = origin), or ``None`` for a
        UAV, which flies over obstacles (no C-obstacles, every cell free).
    fov_radius_m : float
        FOV radius ``r_i`` of the sensor (kept for building the sensor's C-targets).

    Attributes
    ----------
    n_side, n_cells : int
    centroids : (C, 2) float array, cell centroids (row-major)
    rows, cols : (C,) int arrays
    boxes : (C,) shapely geometry array of the cell squares
    radius_m : float, circumradius of the platform (0 for a UAV)
    c_obstacles : list of shapely Polygons (grown obstacles; empty for a UAV)
    free : (C,) bool, free cells (the nodes of G)
    arcs : (E, 2) int, undirected arcs ``(l, i)`` with ``l < i`` between free 4-neighbours
    arc_d_m : (E,) float, eq. (5) arc lengths
    component : (C,) int, connected-component label of each free cell (-1 if not free)

    Examples
    --------
    >>> d = Decomposition(100.0, 5.0, [], None, 10.0)
    >>> d.n_cells, int(d.free.sum()), len(d.arcs)
    (400, 400, 760)
    >>> d.cell_of((12.0, 3.0))
    2
    """

    def __init__(
        self,
        aoi_size_m: float,
        cell_m: float,
        obstacles: Sequence[np.ndarray] | None,
        platform_polygon: np.ndarray | None,
        fov_radius_m: float,
    ) -> None:
        if not (math.isfinite(aoi_size_m) and aoi_size_m > 0):
            raise ValueError(f"aoi_size_m: expected a positive number, got {aoi_size_m}")
        if not (math.isfinite(cell_m) and 0 < cell_m <= aoi_size_m):
            raise ValueError(f"cell_m: expected a number in (0, aoi_size_m={aoi_size_m}], got {cell_m}")
        if not (math.isfinite(fov_radius_m) and fov_radius_m >= 0):
            raise ValueError(f"fov_radius_m: expected a non-negative number, got {fov_radius_m}")
        self.aoi_size_m = float(aoi_size_m)
        self.n_side = int(math.ceil(aoi_size_m / cell_m - 1e-9))
        self.cell_m = self.aoi_size_m / self.n_side
        self.n_cells = self.n_side * self.n_side
        self.fov_radius_m = float(fov_radius_m)
        self.obstacles = _as_polygons(obstacles)

        if platform_polygon is None:
            self.platform_polygon = None
            self.radius_m = 0.0
        else:
            poly = np.asarray(platform_polygon, dtype=float)
            if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3 or not np.all(np.isfinite(poly)):
                raise ValueError(f"platform_polygon: expected a finite (V>=3, 2) array, got shape {poly.shape}")
            self.platform_polygon = poly
            self.radius_m = float(np.max(np.hypot(poly[:, 0], poly[:, 1])))

        n, c = self.n_side, self.cell_m
        k = np.arange(self.n_cells)
        self.rows = k // n
        self.cols = k % n
        x0 = self.cols * c
        y0 = self.rows * c
        self.centroids = np.column_stack([x0 + 0.5 * c, y0 + 0.5 * c])
        self.boxes = shapely.box(x0, y0, x0 + c, y0 + c)

        free = np.ones(self.n_cells, dtype=bool)
        self.c_obstacles: list[Polygon] = []
        if self.platform_polygon is not None:
            # C-obstacles: O (+) disk(R), union over orientations (module docstring)
            grow = self.radius_m * _CIRCUMSCRIBE
            if self.obstacles:
                self.c_obstacles = list(
                    shapely.buffer(np.array(self.obstacles, dtype=object), grow, quad_segs=_QUAD_SEGS)
                    if grow > 0
                    else self.obstacles
                )
                tree = shapely.STRtree(self.boxes)
                hit = tree.query(np.array(self.c_obstacles, dtype=object), predicate="intersects")
                free[np.unique(hit[1])] = False
            # AOI boundary: centroid at least R inside [0, L]^2
            r = self.radius_m
            cx, cy = self.centroids[:, 0], self.centroids[:, 1]
            free &= (cx >= r) & (cx <= self.aoi_size_m - r) & (cy >= r) & (cy <= self.aoi_size_m - r)
        self.free = free
        self._c_union = shapely.union_all(self.c_obstacles) if self.c_obstacles else None
        if self._c_union is not None:
            shapely.prepare(self._c_union)

        # 4-neighbour arcs between free cells (Def 8: adjacent = shared boundary edge)
        east = k[(self.cols < n - 1)]
        east = east[free[east] & free[east + 1]]
        north = k[(self.rows < n - 1)]
        north = north[free[north] & free[north + n]]
        self.arcs = np.concatenate(
            [np.column_stack([east, east + 1]), np.column_stack([north, north + n])]
        ).astype(np.int64)
        # eq. (5): translation of a rigid platform => centroid distance
        self.arc_d_m = np.hypot(*(self.centroids[self.arcs[:, 1]] - self.centroids[self.arcs[:, 0]]).T)

        self._csr = self._build_csr()
        self._directed = (
            np.repeat(np.arange(self.n_cells), np.diff(self._csr.indptr)),
            self._csr.nbr,
            self._csr.arc,
        )
        self.component = np.where(free, connected_labels(self.n_cells, self.arcs), -1)
        self._free_idx = np.flatnonzero(free)
        self._cache: dict[str, Any] = {}

    # ------------------------------------------------------------------ graph forms
    def _build_csr(self) -> _Csr:
        e = len(self.arcs)
        tail = np.concatenate([self.arcs[:, 0], self.arcs[:, 1]])
        head = np.concatenate([self.arcs[:, 1], self.arcs[:, 0]])
        arc = np.concatenate([np.arange(e), np.arange(e)])
        order = np.lexsort((head, tail))
        tail, head, arc = tail[order], head[order], arc[order]
        indptr = np.zeros(self.n_cells + 1, dtype=np.int64)
        np.cumsum(np.bincount(tail, minlength=self.n_cells), out=indptr[1:])
        return _Csr(indptr=indptr, nbr=head, arc=arc)

    @property
    def directed_arcs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Both directions of every arc: ``(tail (2E,), head (2E,), arc_id (2E,))``,
        sorted by tail then head (the CSR order used by the planner)."""
        return self._directed

    @cached_property
    def adjacency_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(indptr, nbr)`` of the CSR adjacency as contiguous int64 arrays (for the compiled searches)."""
        return (np.ascontiguousarray(self._csr.indptr, dtype=np.int64),
                np.ascontiguousarray(self._csr.nbr, dtype=np.int64))

    @cached_property
    def adjacency_lists(self) -> tuple[list[int], list[int]]:
        """``(indptr, nbr)`` of the CSR adjacency as Python lists (for heapq searches)."""
        return self._csr.indptr.tolist(), self._csr.nbr.tolist()

    @cached_property
    def graph(self) -> nx.Graph:
        """Connectivity graph G (Def 8) as a networkx Graph on the free cells; arcs carry
        ``d_m`` (eq. 5). Built on first access (the planner itself uses arrays)."""
        import networkx as nx  # noqa: PLC0415 - lazy: only this view needs it, and a sensor process never asks

        g = nx.Graph()
        g.add_nodes_from(self._free_idx.tolist())
        g.add_edges_from(
            (int(a), int(b), {"d_m": float(d)}) for (a, b), d in zip(self.arcs, self.arc_d_m, strict=True)
        )
        return g

    def segments_clear(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """Whether the platform can translate along each segment ``a -> b`` (K, 2) each.

        True when the segment does not intersect any C-obstacle and both endpoints are
        at least ``R`` inside the AOI (the set ``[R, L - R]^2`` is convex, so then the
        whole segment is). Always True for a UAV (inside the AOI).
        """
        a = np.atleast_2d(np.asarray(a_xy, dtype=float))
        b = np.atleast_2d(np.asarray(b_xy, dtype=float))
        r, L = self.radius_m, self.aoi_size_m
        pts = np.concatenate([a, b], axis=1)
        ok = np.all((pts >= r) & (pts <= L - r), axis=1)
        if self._c_union is not None and np.any(ok):
            lines = shapely.linestrings(np.stack([a[ok], b[ok]], axis=1))
            ok[ok] = ~shapely.intersects(self._c_union, lines)
        out: np.ndarray = ok
        return out

    # ------------------------------------------------------------------ lookups
    def _raw_cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        L, n, c = self.aoi_size_m, self.n_side, self.cell_m
        x, y = xy[:, 0], xy[:, 1]
        inside = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x <= L) & (y >= 0) & (y <= L)
        col = np.clip(np.floor(np.where(inside, x, 0) / c).astype(np.int64), 0, n - 1)
        row = np.clip(np.floor(np.where(inside, y, 0) / c).astype(np.int64), 0, n - 1)
        return inside, row * n + col

    def cells_of(self, xy: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`cell_of` for points ``xy`` (K, 2) -> (K,) int."""
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        inside, k = self._raw_cells(pts)
        out = np.where(inside, k, -1)
        bad = inside & ~self.free[k]
        if np.any(bad):
            if len(self._free_idx) == 0:
                out[bad] = -1
            else:
                fc = self.centroids[self._free_idx]
                d2 = np.sum((pts[bad, None, :] - fc[None, :, :]) ** 2, axis=2)
                out[bad] = self._free_idx[np.argmin(d2, axis=1)]
        return out

    def cell_of(self, xy: ArrayLike) -> int:
        """Cell containing the point ``xy``; the nearest free cell (by centroid) if that
        cell is not free; ``-1`` if the point is outside the AOI (or nothing is free)."""
        return int(self.cells_of(np.asarray(xy, dtype=float).reshape(1, 2))[0])

    # ------------------------------------------------------------------ waypoints
    def path_to_waypoints(
        self,
        path: Sequence[int],
        start_xy: ArrayLike | None = None,
        end_xy: ArrayLike | None = None,
        shortcut: bool = False,
    ) -> np.ndarray:
        """Map a channel (cell indices) to waypoints (W, 2).

        Centroids of the channel, with the interior points where the channel goes
        straight on removed; the first point is replaced by ``start_xy`` and the last by
        ``end_xy`` when given (for a one-cell channel they are added around the
        centroid instead). With ``shortcut=True`` the waypoints are then string-pulled:
        from each kept waypoint we jump to the farthest later one whose segment stays in
        the union of free cells (hence clear of every C-obstacle). Removing collinear
        centroids first is safe: a straight run of adjacent cells is a rectangle, which
        contains the segment from any point of its first cell to the last centroid.
        """
        idx = np.asarray(list(path), dtype=np.int64)
        if idx.size == 0:
            raise ValueError("path: expected at least one cell")
        if np.any((idx < 0) | (idx >= self.n_cells)):
            raise ValueError("path: cell index out of range")
        pts = self.centroids[idx]
        if len(pts) > 2:
            seg = np.diff(pts, axis=0)
            cross = seg[:-1, 0] * seg[1:, 1] - seg[:-1, 1] * seg[1:, 0]
            dot = np.sum(seg[:-1] * seg[1:], axis=1)
            turn = (np.abs(cross) > 1e-9 * self.cell_m**2) | (dot <= 0)
            keep = np.concatenate([[True], turn, [True]])
            pts = pts[keep]
        pts_list = [p for p in pts]
        if start_xy is not None:
            s = np.asarray(start_xy, dtype=float).reshape(2)
            if len(pts_list) >= 2:
                pts_list[0] = s
            else:
                pts_list = [s, pts_list[0]]
        if end_xy is not None:
            e = np.asarray(end_xy, dtype=float).reshape(2)
            if len(pts_list) >= 2:
                pts_list[-1] = e
            else:
                pts_list = [pts_list[0], e]
        out = np.array(pts_list, dtype=float)
        if shortcut and len(out) > 2:
            out = self._string_pull(out)
        return out

    def _string_pull(self, pts: np.ndarray) -> np.ndarray:
        keep = [0]
        i, last = 0, len(pts) - 1
        while i < last:
            cand = np.arange(i + 2, last + 1)
            j = i + 1
            if cand.size:
                ok = self.segments_clear(np.repeat(pts[i][None, :], cand.size, axis=0), pts[cand])
                if np.any(ok):
                    j = int(cand[np.flatnonzero(ok)[-1]])
            keep.append(j)
            i = j
        return pts[keep]


# ---------------------------------------------------------------------- C-targets
def c_target(
    position_xy: ArrayLike,
    velocity_xy: ArrayLike,
    horizon_s: float,
    fov_radius_m: float,
    heading_half_width_rad: float,
    speed_max_mps: float,
    position_sigma_m: float = 0.0,
    min_speed_mps: float = 1e-3,
    arc_points: int = 48,
) -> Polygon:
    """C-target of a partially-observed track (Def 10, Prop 1).

    The positions a Markov target can reach over ``[0, horizon_s]`` with heading within
    ``+- heading_half_width_rad`` of its estimated heading and any speed in
    ``[0, speed_max_mps]`` form a bounded 2-D cone (Prop. 1): the circular sector of
    radius ``speed_max * horizon`` with apex at the position estimate. If the speed
    estimate is below ``min_speed_mps`` (heading undefined) or the half width is at
    least pi, the sector is the full disk. The cone is grown by ``position_sigma_m``
    (pass ``n_sigma * sigma`` for a confidence region) and then by the FOV radius: a
    sensor whose FOV disk intersects the cone has a non-zero probability of detecting
    the target, so the C-target is the Minkowski sum ``cone (+) disk(sigma + r_i)``
    (one buffer, since the sum of two disks is a disk).

    Returns
    -------
    shapely.geometry.Polygon
        The C-target region in the AOI frame (sensor positions).
    """
    p = np.asarray(position_xy, dtype=float).reshape(2)
    v = np.asarray(velocity_xy, dtype=float).reshape(2)
    for name, val in (
        ("horizon_s", horizon_s),
        ("fov_radius_m", fov_radius_m),
        ("speed_max_mps", speed_max_mps),
        ("position_sigma_m", position_sigma_m),
        ("heading_half_width_rad", heading_half_width_rad),
    ):
        if not (math.isfinite(val) and val >= 0):
            raise ValueError(f"{name}: expected a non-negative number, got {val}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("position_xy, velocity_xy: expected finite values")
    reach_m = speed_max_mps * horizon_s
    grow_m = position_sigma_m + fov_radius_m
    apex = shapely.points(p)
    speed = float(np.hypot(*v))
    if reach_m <= 0:
        cone = apex
    elif speed < min_speed_mps or heading_half_width_rad >= math.pi:
        cone = apex.buffer(reach_m, quad_segs=_QUAD_SEGS)
    else:
        heading = math.atan2(v[1], v[0])
        m = max(4, int(math.ceil(arc_points * heading_half_width_rad / math.pi)) + 1)
        ang = heading + np.linspace(-heading_half_width_rad, heading_half_width_rad, m)
        arc = p + reach_m * np.column_stack([np.cos(ang), np.sin(ang)])
        cone = shapely.polygons(np.vstack([p, arc]))
    if grow_m <= 0:
        return cone if isinstance(cone, Polygon) else Polygon()
    return cone.buffer(grow_m, quad_segs=_QUAD_SEGS)


def observation_labels(decomp: Decomposition, c_targets: Sequence[Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """Label cells as observation / void cells and compute ``P_R`` (Defs 6-7, eq. 21).

    A free cell whose centroid lies in (or on the boundary of) C-target ``j`` is an
    observation cell of ``j``; the ``c_j`` observation cells of ``j`` share
    ``P_R = 1 / c_j`` (eq. 21, ``P_R`` uniform over the C-target). A cell in several
    C-targets gets the sum, and its ``owner`` is the C-target contributing most
    (smallest ``c_j``; ties -> lowest ``j``). Void and non-free cells have
    ``P_R = 0``, ``owner = -1``.

    Returns
    -------
    p_r : (C,) float
    owner : (C,) int
    """
    p_r = np.zeros(decomp.n_cells)
    owner = np.full(decomp.n_cells, -1, dtype=np.int64)
    best = np.zeros(decomp.n_cells)
    cx, cy = decomp.centroids[:, 0], decomp.centroids[:, 1]
    for j, region in enumerate(c_targets):
        if region is None or region.is_empty:
            continue
        inside = shapely.intersects_xy(region, cx, cy) & decomp.free
        c_j = int(inside.sum())
        if c_j == 0:
            continue
        share = 1.0 / c_j  # eq. (21)
        p_r[inside] += share
        better = inside & (share > best)
        owner[better] = j
        best[better] = share
    return p_r, owner


def connected_labels(n: int, arcs: np.ndarray) -> np.ndarray:
    """Connected-component label of each of ``n`` nodes of the undirected graph ``arcs`` (E, 2).

    Components are numbered 0, 1, ... in the order of their smallest node (isolated nodes
    are components of their own), the numbering of ``scipy.sparse.csgraph.connected_components``.
    Union-find in numpy: hook the larger root under the smaller across every arc, then jump
    pointers to the roots, until no arc joins two roots. (numpy only: a sensor process loads
    no scipy for this.)

    >>> connected_labels(5, np.array([[3, 1], [4, 2]])).tolist()
    [0, 1, 2, 1, 2]
    """
    parent = np.arange(n, dtype=np.int64)
    arcs = np.asarray(arcs, dtype=np.int64).reshape(-1, 2)
    a, b = arcs[:, 0], arcs[:, 1]
    while True:
        ra, rb = parent[a], parent[b]
        join = ra != rb
        if not join.any():
            break
        np.minimum.at(parent, np.maximum(ra, rb)[join], np.minimum(ra, rb)[join])  # parent[x] <= x always
        while True:  # pointer jumping: every node to its root
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    return np.asarray(np.unique(parent, return_inverse=True)[1], dtype=np.int64)
