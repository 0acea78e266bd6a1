"""Interception time and point of a constant-velocity target (Sec. III-C, Newton's method).

A pursuer at ``p_P`` with speed ``v_P`` intercepts a target moving as
``delta(t) = p_T + v_T t`` (eq. 3 between two maneuvers) at the earliest ``t >= 0``
with ``L(p_P, delta(t)) - r_c = v_P t``, where ``L`` is the travel distance (straight
line, or the obstacle-free channel length) and ``r_c`` the capture radius. The time
and the point ``delta(t)`` are computed together by Newton's method, as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from agents.errors import NoIntercept, PlanningError

__all__ = ["NoIntercept", "intercept_time", "intercept_time_closed_form", "intercept_on_graph"]


_T_CAP_FACTOR = 1e6  # interception later than 1e6 problem time units counts as none


def _vec2(v: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 2 finite numbers, got {v!r}")
    return arr


def _check_speed(v: float) -> float:
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"pursuer_speed_mps: expected a positive number, got {v}")
    return float(v)


def intercept_time_closed_form(
    pursuer_xy: ArrayLike, pursuer_speed_mps: float, target_xy: ArrayLike, target_velocity_xy: ArrayLike,
    capture_radius_m: float = 0.0,
) -> float:
    """Earliest root of ``||d + v_T t|| = v_P t + r_c`` (``d = p_T - p_P``) from the
    quadratic ``(|v_T|^2 - v_P^2) t^2 + 2 (d.v_T - v_P r_c) t + |d|^2 - r_c^2 = 0``;
    ``inf`` when there is none. Reference for :func:`intercept_time`.

    Examples
    --------
    A target 30 m ahead running away at 1 m/s from a 4 m/s pursuer: caught after 10 s,
    or 2 s earlier with a 6 m capture radius. A faster target is never caught.

    >>> float(intercept_time_closed_form((0, 0), 4.0, (30, 0), (1, 0)))
    10.0
    >>> float(intercept_time_closed_form((0, 0), 4.0, (30, 0), (1, 0), capture_radius_m=6.0))
    8.0
    >>> intercept_time_closed_form((0, 0), 1.0, (30, 0), (2, 0))
    inf
    """
    d = _vec2(target_xy, "target_xy") - _vec2(pursuer_xy, "pursuer_xy")
    vt = _vec2(target_velocity_xy, "target_velocity_xy")
    vp, r = _check_speed(pursuer_speed_mps), float(capture_radius_m)
    c = d @ d - r * r
    if c <= 0:
        return 0.0
    a = vt @ vt - vp * vp
    b = 2.0 * (d @ vt - vp * r)
    if abs(a) < 1e-12 * max(1.0, vp * vp):
        return -c / b if b < 0 else math.inf
    disc = b * b - 4 * a * c
    if disc < 0:
        return math.inf
    sq = math.sqrt(disc)
    roots = sorted(((-b - sq) / (2 * a), (-b + sq) / (2 * a)))
    pos = [t for t in roots if t >= 0]
    return pos[0] if pos else math.inf


def intercept_time(
    pursuer_xy: ArrayLike,
    pursuer_speed_mps: float,
    target_xy: ArrayLike,
    target_velocity_xy: ArrayLike,
    capture_radius_m: float = 0.0,
    t_max_s: float = math.inf,
    tol_s: float = 1e-9,
    max_iter: int = 100,
) -> tuple[float, np.ndarray]:
    """Straight-line interception by Newton's method.

    Solves ``f(t) = ||p_T + v_T t - p_P|| - r_c - v_P t = 0`` for its earliest root.
    ``f`` is convex (a norm of an affine map minus a linear term) and ``f(0) > 0`` unless
    already captured, so Newton's method started at ``t = 0`` increases monotonically to
    the earliest root; if a Newton step meets ``f' >= 0`` while ``f > 0``, ``f`` never
    reaches 0 (no interception). A bisection on a bracket is the fallback if Newton
    stalls.

    Returns
    -------
    t_s : float
        Interception time from now.
    point_xy : (2,) array
        Target position ``p_T + v_T t_s`` at that time (the interception waypoint delta).

    Raises
    ------
    NoIntercept
        If there is no root or it is later than ``t_max_s``.
    """
    pp = _vec2(pursuer_xy, "pursuer_xy")
    pt = _vec2(target_xy, "target_xy")
    vt = _vec2(target_velocity_xy, "target_velocity_xy")
    vp = _check_speed(pursuer_speed_mps)
    r = float(capture_radius_m)
    d = pt - pp

    def f(t: float) -> float:
        return math.hypot(*(d + vt * t)) - r - vp * t

    def fprime(t: float) -> float:
        rel = d + vt * t
        n = math.hypot(*rel)
        return (rel @ vt) / n - vp if n > 0 else -vp

    if f(0.0) <= 1e-12 * max(1.0, math.hypot(*d)):  # already captured (up to round-off)
        return 0.0, pt.copy()
    scale_t = (math.hypot(*d) + r) / vp  # time unit of the problem
    t = 0.0
    ft = f(t)
    root = None
    for _ in range(max_iter):
        dfdt = fprime(t)
        if dfdt >= 0:
            raise NoIntercept("the target cannot be reached: the gap never closes", reason="unreachable",
                              t_max_s=t_max_s)
        t_new = t - ft / dfdt  # Newton step on the convex gap function
        if t_new > _T_CAP_FACTOR * max(1.0, scale_t):
            # the gap only closes asymptotically (e.g. equal speeds): no practical interception
            raise NoIntercept("the target cannot be reached in a finite time", reason="infinite", t_max_s=t_max_s)
        if t_new > t_max_s and f(t_max_s) > 0:
            raise NoIntercept(f"no interception before t_max_s={t_max_s}", reason="too_late", t_max_s=t_max_s)
        f_new = f(t_new)
        if f_new < 0:  # overshoot (round-off only, f convex): bisect [t, t_new]
            root = _bisect(f, t, t_new, tol_s * max(1.0, scale_t))
            break
        if abs(t_new - t) <= tol_s * max(1.0, t_new) or f_new <= 1e-12 * max(1.0, vp * scale_t):
            root = t_new
            break
        t, ft = t_new, f_new
    if root is None:
        # fallback: bracket by doubling, then bisection
        hi = max(t, scale_t)
        while f(hi) > 0:
            hi *= 2.0
            if hi > t_max_s or hi > 1e6 * max(1.0, scale_t):
                raise NoIntercept("the target cannot be reached (no bracket)", reason="no_bracket", t_max_s=t_max_s)
        root = _bisect(f, t, hi, tol_s * max(1.0, scale_t))
    if root > t_max_s:
        raise NoIntercept(f"interception at {root:.3f} s is after t_max_s={t_max_s}", reason="too_late",
                          t_max_s=t_max_s)
    return float(root), pt + vt * root


def _bisect(g: Callable[[float], float], lo: float, hi: float, tol: float, max_iter: int = 200) -> float:
    """Bisection for the sign change ``g(lo) > 0 >= g(hi)``; returns the feasible end."""
    for _ in range(max_iter):
        if hi - lo <= tol:
            break
        mid = 0.5 * (lo + hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    return hi


def intercept_on_graph(
    path_length_fn: Callable[[np.ndarray], float],
    pursuer_speed_mps: float,
    target_xy: ArrayLike,
    target_velocity_xy: ArrayLike,
    capture_radius_m: float = 0.0,
    t_max_s: float = math.inf,
    pursuer_xy: ArrayLike | None = None,
    tol_s: float = 1e-3,
    max_iter: int = 60,
) -> tuple[float, np.ndarray]:
    """Interception along obstacle-free channels: earliest ``t`` with
    ``g(t) = (L(delta(t)) - r_c) / v_P - t <= 0``, ``delta(t) = p_T + v_T t``.

    Parameters
    ----------
    path_length_fn : callable
        ``L(goal_xy) -> metres`` from the pursuer's position, e.g.
        ``functools.partial(planner.channel_length_m, decomp, pursuer_xy)``. It may raise
        :class:`~agents.planner.PlanningError` (or return ``inf``) for an unreachable
        goal, which counts as "not yet reachable".
    pursuer_xy : (2,) array, optional
        If given, the straight-line interception time (a lower bound, since
        ``L >= ||delta - p_P||``) starts the search, and when the target is faster than
        the pursuer the straight-line feasible window bounds it.
    tol_s : float
        Width of the final bracket.

    Notes
    -----
    Newton's method with a secant (numerical) derivative inside a maintained bracket
    ``g(lo) > 0 >= g(hi)``; a step leaving the bracket, or a non-negative slope, falls
    back to bisection (or to doubling the time until a bracket is found). With a
    geodesic ``L`` (1-Lipschitz in the goal) and ``|v_T| < v_P``, ``g`` is strictly
    decreasing, so the root is unique. The grid channel length is only piecewise
    continuous (it jumps when delta changes cell); the result is then the feasible end
    of a bracket narrower than ``tol_s`` around the earliest sign change found.

    Returns
    -------
    t_s, point_xy : float, (2,) array
        The feasible side of the final bracket and ``delta(t_s)``.

    Raises
    ------
    NoIntercept
        If no ``t <= t_max_s`` with ``g(t) <= 0`` is found.
    """
    pt = _vec2(target_xy, "target_xy")
    vt = _vec2(target_velocity_xy, "target_velocity_xy")
    vp = _check_speed(pursuer_speed_mps)
    r = float(capture_radius_m)

    def g(t: float) -> float:
        try:
            length = float(path_length_fn(pt + vt * t))
        except PlanningError:
            return math.inf
        if not math.isfinite(length):
            return math.inf
        return (length - r) / vp - t

    lo, t_cap = 0.0, float(t_max_s)
    if pursuer_xy is not None:
        pp = _vec2(pursuer_xy, "pursuer_xy")
        lo, _ = intercept_time(pp, vp, pt, vt, r, t_max_s=t_max_s)  # raises NoIntercept
        if math.hypot(*vt) >= vp:
            # straight-line feasible window [t1, t2]: the graph one lies inside it
            d = pt - pp
            a, b, c = vt @ vt - vp * vp, 2.0 * (d @ vt - vp * r), d @ d - r * r
            if a > 1e-12:
                disc = b * b - 4 * a * c
                t_cap = min(t_cap, (-b + math.sqrt(max(disc, 0.0))) / (2 * a))

    def feasible(t: float, gt: float) -> bool:  # g <= 0 up to round-off
        return gt <= 1e-12 * max(1.0, t)

    g_lo = g(lo)
    if feasible(lo, g_lo):
        return lo, pt + vt * lo
    hi = None

    # Newton phase (secant derivative), keeping the bracket
    t, gt = lo, g_lo
    scale = max(1.0, lo, tol_s)
    for _ in range(max_iter):
        h = max(1e-4, 1e-4 * t)
        gp = (g(t + h) - gt) / h
        step_ok = math.isfinite(gp) and gp < 0 and math.isfinite(gt)
        t_new = t - gt / gp if step_ok else math.nan
        if step_ok and gt > 0 and t_new - t < tol_s:
            # Newton approaches the root of a convex g from the infeasible side without
            # crossing it: probe just past it to close the bracket
            t_new = t + 0.99 * tol_s
        if hi is not None:
            if not (step_ok and lo < t_new < hi):
                t_new = 0.5 * (lo + hi)  # bisection fallback
        elif not step_ok or t_new <= t:
            t_new = 2.0 * t + scale if t > 0 else scale  # expand to find a bracket
        t_new = min(t_new, t_cap) if math.isfinite(t_cap) else t_new
        g_new = g(t_new)
        if feasible(t_new, g_new):
            hi = t_new
        else:
            if t_new >= t_cap:
                raise NoIntercept(f"no interception before t={t_cap:.3f} s", reason="too_late", t_max_s=t_cap)
            lo = t_new
        if hi is not None and hi - lo <= tol_s:
            return hi, pt + vt * hi
        t, gt = t_new, g_new
        if hi == t_new and abs(g_new) <= 0.1 * tol_s:
            # Newton landed (almost) on the root from the feasible side
            return hi, pt + vt * hi
    if hi is None:
        raise NoIntercept("no interception found (the channel length never closes the gap)", reason="unreachable",
                          t_max_s=t_max_s)
    # finish by bisection
    t_s = _bisect(g, lo, hi, tol_s)
    return t_s, pt + vt * t_s
