"""Unicycle model (eq. 1) and inner-loop controllers: waypoint tracking and potential field.

The outer loop (planner) maps a channel to waypoints; these controllers turn the
current waypoint into bounded unicycle inputs ``u = (v, omega)`` with
``0 <= v <= v_max`` and ``|omega| <= omega_max`` (the set ``U`` of Sec. II). The
potential-field controller follows the approach the paper cites ([25]): an attractive
pull to the next waypoint, repulsion from obstacle boundaries within an influence
distance and from other sensors within a separation radius, mapped to ``(v, omega)``
by steering the heading toward the resulting vector.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike
from shapely.geometry.base import BaseGeometry

PoseLike = Sequence[float] | np.ndarray  # (x_m, y_m, theta_rad)

__all__ = [
    "ControlParams",
    "wrap_angle",
    "unicycle_step",
    "advance_waypoint",
    "track_waypoints",
    "as_obstacle_array",
    "ObstacleSet",
    "obstacle_set",
    "potential_field_command",
    "follow_channel",
]


@dataclass(frozen=True)
class ControlParams:
    """Controller parameters.

    Attributes
    ----------
    v_max_mps, omega_max_radps : float
        Input bounds ``0 <= v <= v_max``, ``|omega| <= omega_max``.
    k_heading : float
        Heading gain [1/s]: ``omega = k_heading * heading_error`` (saturated).
    accept_radius_m : float
        A waypoint is reached within this distance (the tracker moves to the next).
    obstacle_influence_m : float
        Obstacles repel within this clearance (from the body, see ``body_radius_m``).
    separation_m : float
        Other sensors repel within this centre distance.
    k_rep : float
        Obstacle repulsion gain (dimensionless): ``v_max k_rep (rho0/rho - 1)`` m/s at
        clearance ``rho < rho0``; heading straight at an obstacle it balances the
        attraction at ``rho = rho0 k_rep / (1 + k_rep)``.
    k_sep : float
        Sensor repulsion gain (dimensionless), same form with ``rho0 = separation_m``.
    k_vortex : float
        Fraction of the sensor repulsion turned 90 deg clockwise, so two sensors meeting
        head-on both veer to their right instead of deadlocking.
    body_radius_m : float
        Radius of the disk bounding the platform; clearances are measured from it.
    approach_gain : float
        Near a waypoint ``v <= approach_gain * omega_max * distance`` so that the
        turning circle (radius ``v / omega``) cannot orbit around it.
    """

    v_max_mps: float
    omega_max_radps: float
    k_heading: float = 2.0
    accept_radius_m: float = 1.0
    obstacle_influence_m: float = 2.0
    separation_m: float = 3.0
    k_rep: float = 1.0
    k_sep: float = 2.0
    k_vortex: float = 0.5
    body_radius_m: float = 0.0
    approach_gain: float = 0.5

    def __post_init__(self) -> None:
        for name in ("v_max_mps", "omega_max_radps", "k_heading", "accept_radius_m", "approach_gain"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"ControlParams.{name}: expected a positive number, got {val}")
        for name in ("obstacle_influence_m", "separation_m", "k_rep", "k_sep", "k_vortex", "body_radius_m"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"ControlParams.{name}: expected a non-negative number, got {val}")


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    wrapped: np.ndarray = (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
    return wrapped


# ---------------------------------------------------------------------- eq. (1)
def unicycle_step(x: ArrayLike, y: ArrayLike, theta: ArrayLike, v: ArrayLike, omega: ArrayLike,
                  dt: float) -> tuple[Any, Any, Any]:
    """Exact integration of the unicycle, eq. (1), over ``dt`` for constant ``(v, omega)``.

    With ``phi = omega dt`` the robot moves on a circular arc; the displacement
    ``v/omega [sin(theta+phi) - sin theta, cos theta - cos(theta+phi)]`` equals
    ``v dt sinc(phi/2) [cos(theta + phi/2), sin(theta + phi/2)]``, which is the form
    used: exact for all ``omega`` and tending to the straight line as ``omega -> 0``.
    Works elementwise on arrays. The heading is returned wrapped to ``[-pi, pi)``.

    Examples
    --------
    Straight ahead, then a quarter circle of radius 2 m (v = 1 m/s, omega = 0.5 rad/s
    for pi s) from the origin heading east: it ends at (2, 2) heading north.

    >>> unicycle_step(0.0, 0.0, 0.0, 1.0, 0.0, 2.0)
    (2.0, 0.0, 0.0)
    >>> x, y, th = unicycle_step(0.0, 0.0, 0.0, 1.0, 0.5, np.pi)
    >>> round(x, 9), round(y, 9), round(th, 9)
    (2.0, 2.0, 1.570796327)
    """
    phi = np.asarray(omega, dtype=float) * dt
    chord = np.asarray(v, dtype=float) * dt * np.sinc(phi / (2 * np.pi))  # np.sinc(x) = sin(pi x)/(pi x)
    mid = np.asarray(theta, dtype=float) + 0.5 * phi
    x_new = np.asarray(x, dtype=float) + chord * np.cos(mid)
    y_new = np.asarray(y, dtype=float) + chord * np.sin(mid)
    th_new = wrap_angle(np.asarray(theta, dtype=float) + phi)
    if np.ndim(x_new) == 0:
        return float(x_new), float(y_new), float(th_new)
    return x_new, y_new, th_new


# ---------------------------------------------------------------------- waypoint tracking
def advance_waypoint(xy: ArrayLike, waypoints: np.ndarray, index: int, accept_radius_m: float) -> int:
    """Index of the waypoint to steer to: skip every waypoint from ``index`` on that is
    within ``accept_radius_m`` (the last one is never skipped)."""
    wps = np.asarray(waypoints, dtype=float)
    p = np.asarray(xy, dtype=float).reshape(2)
    i = int(min(max(index, 0), len(wps) - 1))
    while i < len(wps) - 1 and math.hypot(*(wps[i] - p)) <= accept_radius_m:
        i += 1
    return i


def _steer(theta: float, desired_heading: float, speed_mps: float, dist_m: float,
           params: ControlParams) -> tuple[float, float]:
    """Heading error -> saturated ``omega``; speed reduced by ``cos(error)`` (zero when
    the error exceeds 90 deg: turn on the spot) and near the waypoint."""
    err = float(wrap_angle(desired_heading - theta))
    omega = float(np.clip(params.k_heading * err, -params.omega_max_radps, params.omega_max_radps))
    v = min(speed_mps, params.v_max_mps, params.approach_gain * params.omega_max_radps * dist_m)
    v = max(0.0, v * math.cos(err))
    return v, omega


def track_waypoints(pose: PoseLike, waypoints: np.ndarray, params: ControlParams,
                    index: int = 0) -> tuple[float, float, int]:
    """Waypoint-tracking controller.

    Parameters
    ----------
    pose : (x_m, y_m, theta_rad)
    waypoints : (W, 2) array
    index : int
        Current waypoint (returned by the previous call; 0 at the start of a channel).

    Returns
    -------
    v_mps, omega_radps, index : float, float, int
        Bounded inputs and the (possibly advanced) current waypoint. Within
        ``accept_radius_m`` of the last waypoint the inputs are ``(0, 0)``.
    """
    x, y, theta = (float(c) for c in pose)
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(wps) == 0:
        return 0.0, 0.0, 0
    i = advance_waypoint((x, y), wps, index, params.accept_radius_m)
    dx, dy = wps[i, 0] - x, wps[i, 1] - y
    dist = math.hypot(dx, dy)
    if i == len(wps) - 1 and dist <= params.accept_radius_m:
        return 0.0, 0.0, i
    v, omega = _steer(theta, math.atan2(dy, dx), params.v_max_mps, dist, params)
    return v, omega, i


# ---------------------------------------------------------------------- potential field
def as_obstacle_array(obstacles: Any) -> np.ndarray:
    """Obstacles (shapely polygons, (V, 2) vertex arrays, or a shapely geometry array)
    as a shapely geometry array; pre-convert once and reuse in the control loop."""
    if obstacles is None:
        return np.empty(0, dtype=object)
    if isinstance(obstacles, BaseGeometry):
        return np.array([obstacles], dtype=object)
    if isinstance(obstacles, np.ndarray) and obstacles.dtype == object:
        return obstacles
    out = [o if isinstance(o, BaseGeometry) else shapely.polygons(np.asarray(o, dtype=float)) for o in obstacles]
    arr = np.empty(len(out), dtype=object)
    arr[:] = out
    return arr


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """Obstacles prepared for the potential field once: polygons, boundaries, bounding boxes.

    Build it with :func:`obstacle_set` and reuse it in the control loop (a sensor's
    obstacles do not change during a game).
    """

    polygons: np.ndarray    # (N,) shapely polygons
    boundaries: np.ndarray  # (N,) their boundaries
    bounds: np.ndarray      # (N, 4) [x_min, y_min, x_max, y_max]


def obstacle_set(obstacles: Any) -> ObstacleSet:
    """Anything :func:`as_obstacle_array` takes (or an :class:`ObstacleSet`) as an :class:`ObstacleSet`."""
    if isinstance(obstacles, ObstacleSet):
        return obstacles
    polys = as_obstacle_array(obstacles)
    return ObstacleSet(polys, shapely.boundary(polys), np.asarray(shapely.bounds(polys), dtype=float).reshape(-1, 4))


#: slack of the bounding-box pre-filter (m): far above the rounding of a distance
_BOX_SLACK_M = 1e-6


def _field(xy: np.ndarray, goal_xy: np.ndarray, obstacles: ObstacleSet, others: np.ndarray,
           params: ControlParams) -> tuple[np.ndarray, float]:
    """Attractive + repulsive field at ``xy`` in velocity units (m/s)."""
    to_goal = goal_xy - xy
    dist = float(np.hypot(*to_goal))
    force = params.v_max_mps * to_goal / dist if dist > 1e-9 else np.zeros(2)

    rho0 = params.obstacle_influence_m
    if obstacles.polygons.size and rho0 > 0 and params.k_rep > 0:
        # only obstacles whose bounding box is within the influence zone can repel (the
        # boundary is no nearer than the box from outside it); the others are skipped,
        # which leaves the field unchanged (the same obstacles, in the same order, add up)
        b = obstacles.bounds
        gap = np.hypot(np.maximum(np.maximum(b[:, 0] - xy[0], xy[0] - b[:, 2]), 0.0),
                       np.maximum(np.maximum(b[:, 1] - xy[1], xy[1] - b[:, 3]), 0.0))
        cand = np.flatnonzero(gap <= rho0 + params.body_radius_m + _BOX_SLACK_M)
        polys, bnd = obstacles.polygons[cand], obstacles.boundaries[cand]
        pt = shapely.points(xy)
        d_bnd = shapely.distance(pt, bnd)
        inside = shapely.contains_xy(polys, xy[0], xy[1])
        clear = np.where(inside, 0.0, d_bnd - params.body_radius_m)
        near = clear < rho0
        if np.any(near):
            lines = shapely.shortest_line(pt, bnd[near])
            q = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1, :]  # nearest boundary points
            away = xy - q
            norm = np.hypot(away[:, 0], away[:, 1])
            unit = np.divide(away, norm[:, None], out=np.zeros_like(away), where=norm[:, None] > 1e-12)
            unit[inside[near]] *= -1.0  # inside: the boundary point is the way out
            rho = np.maximum(clear[near], 1e-3)
            mag = params.v_max_mps * params.k_rep * (rho0 / rho - 1.0)  # repulsion, 0 at rho0
            force = force + np.sum(mag[:, None] * unit, axis=0)

    s0 = params.separation_m
    if others.size and s0 > 0 and params.k_sep > 0:
        rel = xy[None, :] - others
        d = np.hypot(rel[:, 0], rel[:, 1])
        near = d < s0
        if np.any(near):
            rel, d = rel[near], np.maximum(d[near], 1e-3)
            unit = rel / d[:, None]
            mag = params.v_max_mps * params.k_sep * (s0 / d - 1.0)
            rep = mag[:, None] * unit
            swirl = params.k_vortex * np.column_stack([rep[:, 1], -rep[:, 0]])  # 90 deg clockwise
            force = force + np.sum(rep + swirl, axis=0)
    return force, dist


def potential_field_command(
    pose: PoseLike,
    goal_xy: ArrayLike,
    obstacles: Any,
    others_xy: ArrayLike | None,
    params: ControlParams,
) -> tuple[float, float]:
    """Inner-loop potential-field controller ([25] in the paper).

    The field (in m/s) is ``F = v_max * unit(goal - p)`` plus, for each obstacle whose
    clearance ``rho`` (distance from the body disk to the obstacle boundary) is below
    ``obstacle_influence_m = rho0``, ``v_max k_rep (rho0/rho - 1)`` along the outward
    normal, plus, for each other sensor closer than ``separation_m = s0``,
    ``v_max k_sep (s0/d - 1)`` away from it with a clockwise swirl ``k_vortex``. Both
    repulsions vanish at the edge of their zone and grow without bound at contact. The robot
    steers toward ``F``: ``omega = sat(k_heading * error)``, and
    ``v = min(|F|, v_max, approach_gain * omega_max * dist) * max(cos(error), 0)``.

    Parameters
    ----------
    pose : (x_m, y_m, theta_rad)
    goal_xy : (2,) the current waypoint
    obstacles : polygons, vertex arrays, the output of :func:`as_obstacle_array`, or (fastest,
        built once) of :func:`obstacle_set`
    others_xy : (K, 2) positions of the other sensors (K may be 0)

    Returns
    -------
    v_mps, omega_radps : float
        Within ``[0, v_max]`` and ``[-omega_max, omega_max]``.
    """
    x, y, theta = (float(c) for c in pose)
    xy = np.array([x, y])
    goal = np.asarray(goal_xy, dtype=float).reshape(2)
    obs = obstacle_set(obstacles)
    others = np.asarray(others_xy, dtype=float).reshape(-1, 2) if others_xy is not None else np.empty((0, 2))
    force, dist = _field(xy, goal, obs, others, params)
    mag = float(np.hypot(*force))
    if mag < 1e-9:
        return 0.0, 0.0
    return _steer(theta, math.atan2(force[1], force[0]), mag, dist, params)


def follow_channel(
    pose: PoseLike,
    waypoints: np.ndarray,
    index: int,
    obstacles: Any,
    others_xy: ArrayLike | None,
    params: ControlParams,
) -> tuple[float, float, int]:
    """Waypoint sequencing of :func:`track_waypoints` with the potential-field inner loop
    of :func:`potential_field_command` toward the current waypoint.

    Returns ``(v_mps, omega_radps, index)``; ``(0, 0, last)`` once the last waypoint is
    within ``accept_radius_m``.
    """
    x, y, _ = (float(c) for c in pose)
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(wps) == 0:
        return 0.0, 0.0, 0
    i = advance_waypoint((x, y), wps, index, params.accept_radius_m)
    if i == len(wps) - 1 and math.hypot(*(wps[i] - (x, y))) <= params.accept_radius_m:
        return 0.0, 0.0, i
    v, omega = potential_field_command(pose, wps[i], obstacles, others_xy, params)
    return v, omega, i
