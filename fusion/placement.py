"""Initial deployment ``X0*`` of the sensor network (paper, Section III-C, eq. 22).

At the onset of the game every track is unobserved (``Z^0 = {}``, ``P_R = 0``), so all
``N`` sensors are placed at once by maximising the probability of detecting unobserved
Markov tracks, eq. (19), over the sensor positions::

    X0* = argmax_X P_S(X)   subject to  0 <= x_i <= L,  0 <= y_i <= L      (22)

The paper solves this nonlinear program by sequential quadratic programming; so does
:func:`optimal_deployment` (``scipy.optimize.minimize(method='SLSQP')`` on ``-P_S``
with box bounds). ``P_S`` is evaluated by :func:`agents.coverage.detection_probability`.

How it is solved, and why not by SLSQP alone
--------------------------------------------
``P_S`` is only piecewise smooth in ``X``, and with a discrete ``f_p`` it is not even
continuous: a maneuver point inside a FOV is detected for sure, one just outside it
about half the time, so ``P_S`` jumps by about ``w_p / 2`` whenever a point crosses a
FOV edge. It also has many local maxima (permutations of a good layout; stacked pairs
for ``k = 2``). SLSQP alone, started from the sensors' standing positions, stalls
early (on the paper scenario it lifts P_S from 0.51 to 0.54, where the pipeline below
reaches 0.64). So :func:`optimal_deployment` does, deterministically:

1. **greedy warm start**: sensors placed one at a time (largest FOV first) on the best
   cell of an 11 x 11 grid given those already placed (scored by ``sum_{k'<=k} P_S^{k'}``
   so that ``k >= 2`` can rank the first sensors), then up to two **best-response
   sweeps** (each sensor moved to its best cell given the others), which undo the
   classic greedy mistake of a first sensor in the centre. All candidate cells of one
   sensor are scored at once by :func:`agents.coverage.detection_gain` (eq. 20);
2. **SLSQP** (``scipy.optimize.minimize(method='SLSQP')`` on ``-P_S``, box bounds, in
   AOI units ``u = x / L`` so that its first step is metres, not millimetres) from the
   greedy layout, from ``x0`` if given, and from layouts drawn from ``rng``; gradients
   by forward differences of absolute step ``fd_step_m`` (0.5 m). The number of ``P_S``
   evaluations is capped (``max_evals``) so the run time is bounded and reproducible;
   every evaluated layout (finite-difference probes included) is a candidate;
3. **compass search** on the best layout: each sensor tries its 8 neighbours ``h``
   away (scored at once by eq. 20), ``h`` halving from half a grid cell down to
   ``fd_step_m / 4``. It climbs where the jumps of ``P_S`` mislead the gradient.

Each stage can only increase ``P_S`` (but see the clearance projection below); the
answer is never worse than ``x0`` when ``x0`` is feasible.

Obstacle clearance of ground vehicles
-------------------------------------
Eq. (22) only bounds the positions by the AOI; a UGV, however, cannot stand inside an
obstacle. Sensors with a finite ``clearance_m`` (UGVs: the platform radius) are, after
each SLSQP run, *projected* to the nearest point (to within ``projection_step_m``)
that lies in the AOI and outside every obstacle grown by that clearance (see
:func:`project_to_clearance`). The projected layouts are compared by their ``P_S``, so
the answer is the best *feasible* layout found. Sensors with ``NaN`` clearance (UAVs)
may end over obstacles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.optimize import minimize

from agents import coverage
from fusion.base import FusionConfigError

__all__ = ["optimal_deployment", "project_to_clearance"]

_GREEDY_CELLS = 11          # greedy / best-response candidates: an 11 x 11 grid of cell centres
_SWEEPS = 2                 # best-response sweeps over the coarse grid after the greedy placement
_POLISH_PASSES = 2          # compass-search passes per step size
_FTOL = 1e-7                # SLSQP stopping tolerance on -P_S (P_S is in [0, 1])


def _obstacle_union(obstacles: Sequence[Any]) -> shapely.Geometry | None:
    """Union of the obstacles (shapely geometries or ``(n, 2)`` vertex arrays)."""
    polys = [o if isinstance(o, shapely.Geometry) else shapely.Polygon(np.asarray(o, dtype=float))
             for o in obstacles]
    polys = [p for p in polys if not p.is_empty]
    if not polys:
        return None
    return shapely.union_all(polys)


def project_to_clearance(
    xy_m: np.ndarray,
    aoi_size_m: float,
    obstacles: Sequence[Any],
    clearance_m: np.ndarray,
    *,
    step_m: float = 0.25,
) -> np.ndarray:
    """Move each ground sensor out of the obstacles grown by its clearance.

    Parameters
    ----------
    xy_m : (N, 2) array
        Sensor positions.
    aoi_size_m : float
        ``L``; the AOI is ``[0, L] x [0, L]``.
    obstacles : sequence
        Obstacles as shapely polygons or ``(n, 2)`` vertex arrays.
    clearance_m : (N,) array
        Platform clearance per sensor; ``NaN`` for sensors that may stand over
        obstacles (UAVs), which are never moved.
    step_m : float
        Resolution of the search grid.

    Returns
    -------
    (N, 2) array
        Positions; a sensor whose position is inside its grown obstacles
        (``shapely.contains_xy``) is moved to the nearest candidate that lies in the
        AOI and not inside them. Candidates are a square grid of spacing ``step_m``
        around the sensor (its half-width doubling until a feasible point is found)
        plus the exact nearest point of the grown obstacles' boundary (pushed out by
        ``1e-6 m``), so the result is within ``step_m`` of the true nearest feasible
        point and exact when that point lies on one obstacle's boundary.
    """
    xy = np.array(xy_m, dtype=float, copy=True)
    clearance = np.asarray(clearance_m, dtype=float)
    union = _obstacle_union(obstacles)
    if union is None:
        return xy
    L = float(aoi_size_m)
    for c in np.unique(clearance[np.isfinite(clearance)]):
        grown = _grown(union, c)
        idx = np.flatnonzero((clearance == c) & shapely.contains_xy(grown, xy[:, 0], xy[:, 1]))
        for i in idx:  # only the few violating sensors; the search itself is vectorised
            xy[i] = _nearest_feasible(xy[i], grown, L, step_m, c)
    return xy


def _nearest_feasible(p: np.ndarray, grown: shapely.Geometry, L: float, step_m: float, c: float) -> np.ndarray:
    # exact candidate: the nearest point of the grown obstacles' boundary, nudged outwards
    q = shapely.get_coordinates(shapely.shortest_line(grown.boundary, shapely.Point(p)))[0]
    d = q - p
    n = float(np.hypot(*d))
    exact = q + (d / n if n > 0 else 0.0) * 1e-6
    # where that boundary point lies on the AOI's edge the nudge leaves the AOI: clipped back,
    # it is the answer (a point on the obstacle's boundary is not inside it)
    exact = np.vstack([exact, np.clip(exact, 0.0, L)])
    half = 2.0 * max(c, step_m) + 4.0 * step_m
    while True:
        m = int(np.ceil(half / step_m))
        g = np.arange(-m, m + 1) * step_m
        gx, gy = np.meshgrid(g, g)
        cand = np.vstack([np.column_stack([p[0] + gx.ravel(), p[1] + gy.ravel()]), exact])
        ok = ((cand >= 0.0) & (cand <= L)).all(axis=1) & ~shapely.contains_xy(grown, cand[:, 0], cand[:, 1])
        if ok.any():
            dist = np.hypot(cand[ok, 0] - p[0], cand[ok, 1] - p[1])
            return np.asarray(cand[ok][int(np.argmin(dist))], dtype=float)
        if half > 2.0 * L:
            raise FusionConfigError("no point of the AOI is clear of the obstacles grown by the clearance "
                                    f"{c} m: a ground sensor cannot be placed", name="clearance_m", value=c)
        half *= 2.0


def _coarse_grid(L: float) -> np.ndarray:
    g = (np.arange(_GREEDY_CELLS) + 0.5) * (L / _GREEDY_CELLS)
    gx, gy = np.meshgrid(g, g)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _grown(union: shapely.Geometry, clearance: float) -> shapely.Geometry:
    """The obstacles grown by a platform's clearance (its C-obstacles)."""
    return union.buffer(float(clearance)) if clearance > 0 else union


class _Clearances:
    """The obstacles' union and its growths by each clearance asked for, built once per
    :func:`optimal_deployment` (the greedy, best-response and compass stages ask for the same
    few growths about a hundred times; a growth is a pure function of the union and the clearance)."""

    def __init__(self, union: shapely.Geometry | None) -> None:
        self.union = union
        self._grown: dict[float, shapely.Geometry] = {}

    def grown(self, clearance: float) -> shapely.Geometry:
        g = self._grown.get(clearance)
        if g is None:
            assert self.union is not None, "no obstacles to grow"
            g = self._grown[clearance] = _grown(self.union, clearance)
            shapely.prepare(g)  # repeated point tests: the same answers, faster
        return g


def _clear_candidates(cand: np.ndarray, union: _Clearances, clearance: float,
                      all_if_none: bool = True) -> np.ndarray:
    """The candidates a sensor may stand on: all of them for a UAV, the clear ones for a UGV
    (all of them if none is clear and ``all_if_none``, else none)."""
    if union.union is None or not np.isfinite(clearance):
        return cand
    grown = union.grown(float(clearance))
    keep = ~shapely.contains_xy(grown, cand[:, 0], cand[:, 1])
    return cand[keep] if keep.any() or not all_if_none else cand


def _greedy_layout(radii: np.ndarray, L: float, free_points: np.ndarray, weights: np.ndarray,
                   prior: coverage.TrackPrior, k: int,
                   union: _Clearances, clearance: np.ndarray) -> np.ndarray:
    """Place sensors one at a time (largest FOV first) at the best coarse-grid candidate.

    The score is ``sum_{k'=1..k} P_S^{k'}``: for ``k = 1`` plain coverage; for ``k >= 2``
    it also rewards the overlaps that ``P_S^k`` needs, which ``P_S^k`` alone cannot rank
    while fewer than ``k`` sensors are placed (it is 0 for every candidate).
    """
    cand = _coarse_grid(L)
    order = np.argsort(-radii, kind="stable")
    xy = np.zeros((radii.size, 2))
    placed: list[int] = []
    for i in order:
        ci = _clear_candidates(cand, union, clearance[i])
        sub = np.column_stack([np.vstack([xy[placed], ci[:1]]), np.append(radii[placed], radii[i])])
        score = np.zeros(len(ci))
        for kk in range(1, min(k, len(placed) + 1) + 1):
            score += coverage.detection_gain(sub, len(placed), ci, free_points, weights, prior, k=kk)
        xy[i] = ci[int(np.argmax(score))]
        placed.append(int(i))
    return xy


def _best_response(xy: np.ndarray, radii: np.ndarray, L: float, free_points: np.ndarray, weights: np.ndarray,
                   prior: coverage.TrackPrior, k: int,
                   union: _Clearances, clearance: np.ndarray, sweeps: int) -> np.ndarray:
    """Block coordinate ascent: move each sensor in turn to its best coarse-grid cell (eq. 20).

    Undoes the classic failure of greedy placement (the first sensor takes the centre,
    which is no longer right once the others are placed). Stops after ``sweeps`` sweeps
    or when no sensor moves; P_S never decreases.
    """
    xy = xy.copy()
    if radii.size < k:
        return xy
    cand = _coarse_grid(L)
    for _ in range(sweeps):
        moved = False
        for i in np.argsort(-radii, kind="stable"):
            ci = _clear_candidates(cand, union, clearance[i])
            gain = coverage.detection_gain(np.column_stack([xy, radii]), int(i), ci, free_points, weights, prior, k=k)
            j = int(np.argmax(gain))
            if gain[j] > 1e-12:
                xy[i] = ci[j]
                moved = True
        if not moved:
            break
    return xy


def _pattern_polish(xy: np.ndarray, radii: np.ndarray, L: float, free_points: np.ndarray, weights: np.ndarray,
                    prior: coverage.TrackPrior, k: int,
                    union: _Clearances, clearance: np.ndarray, h0: float, h_min: float) -> np.ndarray:
    """Compass search: try each sensor at its 8 neighbours ``h`` away, halving ``h`` from ``h0`` to ``h_min``.

    ``P_S`` jumps where a maneuver point crosses a FOV edge (a point inside a disk is
    detected for sure, one just outside about half the time), so finite-difference
    gradients can point nowhere near uphill; this derivative-free pass, evaluated for
    all 8 moves of a sensor at once by eq. (20), finishes what SLSQP cannot. It never
    decreases P_S and keeps UGVs clear of the grown obstacles.
    """
    xy = xy.copy()
    if radii.size < k:
        return xy
    sq = np.array([[-1, -1], [0, -1], [1, -1], [-1, 0], [1, 0], [-1, 1], [0, 1], [1, 1]], dtype=float)
    h = h0
    while h >= h_min * (1 - 1e-9):
        for _ in range(_POLISH_PASSES):
            moved = False
            for i in np.argsort(-radii, kind="stable"):
                ci = np.clip(xy[i] + h * sq, 0.0, L)
                ci = _clear_candidates(ci[np.any(ci != xy[i], axis=1)], union, clearance[i], all_if_none=False)
                if len(ci) == 0:
                    continue
                gain = coverage.detection_gain(np.column_stack([xy, radii]), int(i), ci, free_points, weights,
                                               prior, k=k)
                j = int(np.argmax(gain))
                if gain[j] > 1e-12:
                    xy[i] = ci[j]
                    moved = True
            if not moved:
                break
        h /= 2.0
    return xy


class _EvalBudget(Exception):
    """Raised inside the objective to stop SLSQP after its evaluation budget."""


@dataclass
class _Seen:
    """What one SLSQP start has evaluated: how many layouts, the best P_S and its layout."""

    n: int
    p: float
    xy: np.ndarray


def optimal_deployment(
    radii_m: Sequence[float] | np.ndarray,
    aoi_size_m: float,
    free_points: np.ndarray,
    weights: np.ndarray,
    prior: coverage.TrackPrior,
    k: int = 1,
    *,
    obstacles: Sequence[Any] = (),
    clearance_m: Sequence[float] | np.ndarray | None = None,
    x0: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    maxiter: int = 100,
    n_starts: int = 2,
    fd_step_m: float = 0.5,
    projection_step_m: float = 0.25,
    max_evals: int | None = None,
) -> np.ndarray:
    """Initial sensor positions ``X0* = argmax_X P_S(X)`` in the AOI (eq. 22).

    Parameters
    ----------
    radii_m : (N,) array
        FOV radius of each sensor.
    aoi_size_m : float
        ``L``: every position satisfies ``0 <= x, y <= L``.
    free_points, weights : (P, 2) and (P,) arrays
        Maneuver positions and their weights (``f_p``, normalised by
        :func:`agents.coverage.detection_probability`).
    prior : agents.coverage.TrackPrior
        Heading, speed and leg-duration prior of unobserved tracks (eqs. 18-19).
    k : int
        Number of distinct sensors that must see a leg.
    obstacles : sequence
        Convex obstacles (shapely polygons or ``(n, 2)`` vertex arrays).
    clearance_m : (N,) array, optional
        Per sensor: ``NaN`` if it may stand over obstacles (UAV), else the platform
        radius (UGV). ``None``: no sensor is constrained.
    x0 : (N, 2) array, optional
        A starting layout (clipped to the AOI), e.g. where the sensors stand.
    rng : numpy.random.Generator, optional
        Draws the random starting layouts; ``np.random.default_rng(0)`` if omitted.
        The same seed gives the same answer.
    maxiter : int
        SLSQP iterations per start.
    n_starts : int
        Number of SLSQP starts, taken in this order: the greedy layout, ``x0`` (if
        given), then layouts drawn uniformly in the AOI from ``rng``. The default (2)
        is greedy + ``x0``, or greedy + one random layout without ``x0``.
    fd_step_m : float
        Absolute forward-difference step of the gradient (``P_S`` is piecewise smooth).
    projection_step_m : float
        Grid resolution of the clearance projection (:func:`project_to_clearance`).
    max_evals : int, optional
        Total number of ``P_S`` evaluations by SLSQP over all starts (default
        ``maxiter * (N + 1)``, about ``maxiter / 2`` finite-difference gradients of
        ``2 N + 1`` evaluations). The greedy start gets a double share, the others
        an equal share of what is left; a start that converges early leaves the rest
        to the next. When a share runs out, the start stops at the best
        layout it has evaluated. Counting evaluations (not seconds) keeps the result
        deterministic.

    Returns
    -------
    (N, 2) array
        The best layout found: in the AOI, every UGV outside the obstacles grown by
        its clearance (projected after optimisation, see the module docstring).

    Raises
    ------
    FusionConfigError
        On inconsistent shapes or non-positive sizes.
    """
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    n = radii.size
    L = float(aoi_size_m)
    if n == 0:
        return np.zeros((0, 2))
    if not (np.isfinite(radii).all() and (radii > 0).all()):
        raise FusionConfigError(f"radii_m must be positive and finite, got {radii}", name="radii_m", value=radii)
    if not (np.isfinite(L) and L > 0):
        raise FusionConfigError(f"aoi_size_m must be positive, got {aoi_size_m}", name="aoi_size_m", value=aoi_size_m)
    if int(k) < 1:
        raise FusionConfigError(f"k must be >= 1, got {k}", name="k", value=k)
    if int(maxiter) < 1 or int(n_starts) < 1 or not fd_step_m > 0 or not projection_step_m > 0:
        raise FusionConfigError("maxiter and n_starts must be >= 1, fd_step_m and projection_step_m > 0")
    clearance = np.full(n, np.nan) if clearance_m is None else np.asarray(clearance_m, dtype=float).reshape(-1)
    if clearance.shape != (n,):
        raise FusionConfigError(f"clearance_m must have one entry per sensor ({n}), got {clearance.shape}",
                                name="clearance_m", value=clearance.shape)
    free_points = np.asarray(free_points, dtype=float)
    weights = np.asarray(weights, dtype=float)
    rng = np.random.default_rng(0) if rng is None else rng
    union = _obstacle_union(obstacles)

    ps = coverage.DetectionProbability(free_points, weights, prior, k=k)  # eq. (19), incremental between probes

    def p_s(xy: np.ndarray) -> float:
        return ps(np.column_stack([xy, radii]))

    # starts, in this order (the first n_starts are run): the greedy layout (usually the
    # best), x0 if given, then uniform random layouts drawn from rng
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (n, 2):
            raise FusionConfigError(f"x0 must have shape ({n}, 2), got {x0.shape}", name="x0", value=x0.shape)
    grown = _Clearances(union)
    greedy = _greedy_layout(radii, L, free_points, weights, prior, int(k), grown, clearance)
    starts: list[np.ndarray] = [_best_response(greedy, radii, L, free_points, weights, prior, int(k), grown,
                                               clearance, _SWEEPS)]
    if x0 is not None and len(starts) < n_starts:
        starts.append(np.clip(x0, 0.0, L))
    while len(starts) < n_starts:
        starts.append(rng.uniform(0.0, L, size=(n, 2)))

    # SLSQP works on u = xy / L in the unit square: with its initial unit Hessian the first
    # step is the gradient itself, which in metres (|dP_S/dx| ~ 1e-3 / m) would be a few mm
    # and end the run on the ftol test at once; in AOI units it is a few FOV radii.
    bounds = [(0.0, 1.0)] * (2 * n)
    budget = int(maxiter) * (n + 1) if max_evals is None else int(max_evals)
    weight = np.ones(len(starts))
    weight[0] = 2.0  # the greedy start is usually the best: it gets a double share
    best_xy, best_p = starts[0], -np.inf
    used = 0
    for j, s in enumerate(starts):
        # its share of what is left of the budget (a start that converges early leaves the rest)
        share = max(int((budget - used) * weight[j] / weight[j:].sum()), 2 * n + 2)
        seen = _Seen(n=0, p=-np.inf, xy=s)

        def objective(u: np.ndarray, seen: _Seen = seen, share: int = share) -> float:
            if seen.n >= share:
                raise _EvalBudget
            seen.n += 1
            xy = np.clip(u.reshape(n, 2), 0.0, 1.0) * L
            p = p_s(xy)
            if p > seen.p:  # every evaluated layout (finite-difference probes too) is a candidate
                seen.p, seen.xy = p, xy
            return -p

        try:
            minimize(objective, s.ravel() / L, method="SLSQP", bounds=bounds,
                     options={"maxiter": int(maxiter), "eps": float(fd_step_m) / L, "ftol": _FTOL})
        except _EvalBudget:
            pass
        used += seen.n
        xy, p = seen.xy, seen.p
        if union is not None and np.isfinite(clearance).any():
            moved = project_to_clearance(xy, L, [union], clearance, step_m=projection_step_m)
            if not np.array_equal(moved, xy):
                xy, p = moved, p_s(moved)
                # projecting can cost more than SLSQP gained: fall back to the (projected) start
                s_clear = project_to_clearance(s, L, [union], clearance, step_m=projection_step_m)
                p_start = p_s(s_clear)
                if p_start > p:
                    xy, p = s_clear, p_start
        if p > best_p:
            best_xy, best_p = xy, p
    # derivative-free finish on the best layout, from half a coarse cell down to a quarter FD step
    return _pattern_polish(best_xy, radii, L, free_points, weights, prior, int(k), grown, clearance,
                           h0=0.5 * L / _GREEDY_CELLS, h_min=0.25 * float(fd_step_m))
