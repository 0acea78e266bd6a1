"""Turns a scenario into the method's inputs: G_i, f_p and the prior of unobserved tracks.

Agents, fusion (X0*, eq. 22) and the metrics all start from the same three inputs, so they
live here rather than in any one node:

* :func:`decomposition_for` -- sensor i's cell decomposition and connectivity graph G_i
  (Defs. 6-8, 10), which depends only on its platform, its FOV radius and the map;
* :func:`free_points_for` -- f_p, uniform over free space on the planner's grid;
* :func:`track_prior` -- what is known of unobserved tracks (eqs. 18-19).

Caches. Building G_i or f_p takes tens of milliseconds, and in one process (``sim play``,
``sim batch``) many agents of the same kind ask for the same one, so both are memoised
with :func:`functools.lru_cache`. The cache key is *every value the computation reads*
(AOI side, cell side or grid spacing, obstacle vertices, platform polygon, FOV radius),
not the :class:`~protocol.scenario.Scenario` object: two scenarios that differ in any of
these values get different entries, and equal values always give an equal result, so a
hit can never return another scenario's graph. The functions are pure, so a cold cache
and a warm one give the same answer: each process (spawned, forked or started by hand)
fills its own cache on first use and nothing relies on a parent having filled it. Cached
values are shared between callers: the free-point arrays are returned read-only, and a
:class:`~agents.decomposition.Decomposition` is only read by its users (it memoises its
own shortest channels, a pure function of the graph, so sharing that memo is correct too).
"""

from __future__ import annotations

import functools

import numpy as np

from agents import coverage
from agents.decomposition import Decomposition
from protocol.scenario import Scenario

Points = tuple[tuple[float, float], ...]


@functools.lru_cache(maxsize=64)
def _decomposition(aoi: float, cell: float, obstacles: tuple[Points, ...], polygon: Points | None,
                   fov: float) -> Decomposition:
    # the key is every input of Decomposition: the same values give the same G_i (see the module docstring)
    obs = [np.asarray(o, dtype=float) for o in obstacles]
    poly = None if polygon is None else np.asarray(polygon, dtype=float)
    return Decomposition(aoi, cell, obs, poly, fov)


def decomposition_for(scenario: Scenario, sensor_id: int) -> Decomposition:
    """G_i of sensor ``sensor_id``: its platform, its FOV radius and the scenario's map (Defs. 6-8, 10).

    Agents of the same kind share one (cached) decomposition: treat it as read-only.

    Examples
    --------
    >>> from protocol.scenario import load
    >>> sc = load("deploy/scenarios/small.toml")
    >>> uav = next(s.id for s in sc.sensors if not s.is_ugv)
    >>> d = decomposition_for(sc, uav)
    >>> bool(d.free.all())  # a UAV flies over obstacles: every cell is free
    True
    >>> decomposition_for(sc, uav) is d  # same platform, same map: the same graph
    True
    """
    s = scenario.sensor(sensor_id)
    return _decomposition(scenario.aoi.size_m, scenario.aoi.cell_m, tuple(o.vertices for o in scenario.obstacles),
                          s.polygon, s.fov_radius_m)


def track_prior(scenario: Scenario) -> coverage.TrackPrior:
    """What is known of unobserved tracks (eqs. 18-19): heading, speed, leg durations f_t (uniform).

    Examples
    --------
    >>> from protocol.scenario import load
    >>> prior = track_prior(load("deploy/scenarios/small.toml"))
    >>> abs(sum(prior.duration_pmf) - 1.0) < 1e-12
    True
    """
    p, t = scenario.planner, scenario.targets
    n = len(p.prior_durations_s)
    return coverage.TrackPrior(heading_rad=p.prior_heading_rad, speed_mps=(t.v_min_mps, t.v_max_mps),
                               durations_s=tuple(p.prior_durations_s), duration_pmf=tuple([1.0 / n] * n))


@functools.lru_cache(maxsize=16)
def _free_points(aoi: float, spacing: float, obstacles: tuple[Points, ...]) -> tuple[np.ndarray, np.ndarray]:
    # the key is every input of free_space_points; the arrays are shared, so nobody may write to them
    pts, wts = coverage.free_space_points(aoi, spacing, [np.asarray(o, dtype=float) for o in obstacles])
    pts.flags.writeable = False
    wts.flags.writeable = False
    return pts, wts


def free_points_for(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """f_p: points uniform over free space (obstacles excluded) on the planner's grid, and their weights.

    The arrays are shared by every caller with the same map: they are read-only.

    Examples
    --------
    >>> from protocol.scenario import load
    >>> pts, wts = free_points_for(load("deploy/scenarios/small.toml"))
    >>> pts.shape[1], len(pts) == len(wts), abs(float(wts.sum()) - 1.0) < 1e-9
    (2, True, True)
    """
    return _free_points(scenario.aoi.size_m, scenario.planner.ps_spacing_m,
                        tuple(o.vertices for o in scenario.obstacles))
