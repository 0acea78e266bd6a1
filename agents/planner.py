"""Arc rewards and channel search on a sensor's connectivity graph (eqs 4, 5, 20, 23).

The planner takes the per-cell probabilities as arrays (dependency injection): the
caller computes ``P_S`` with the sensor sitting at each cell centroid (eqs 19-20, in
``agents.coverage``) and ``P_R`` from the C-targets (eq. 21, in
:func:`agents.decomposition.observation_labels`).

Detection objective and the A* cost transform
---------------------------------------------
Eq. (23) maximises ``J(mu) = sum_{(l,i) in mu} R(l,i)`` over channels from the
sensor's cell ``kappa_0``, with eq. (4)
``R(l,i) = w_S dP_S(l,i) + w_R P_R(i) - w_d d(l,i)`` and eq. (20)
``dP_S(l,i) = P_S(i) - P_S(l)``. ``kappa_f`` is the end of the maximising channel: the
goal and the channel are chosen together, over every reachable cell of G_i, and "stay"
(the empty channel at ``kappa_0``, ``J = 0``) is a candidate like any other; observation
cells compete by their reward (:func:`detection_goal`).

* The ``dP_S`` term telescopes: ``sum w_S dP_S = w_S (P_S(kappa_f) - P_S(kappa_0))``,
  a potential difference that depends on the end cell only. So for every end cell the
  best channel is a shortest path with arc costs ``w_d d(l,i) - w_R P_R(i)``, and one
  Dijkstra from ``kappa_0`` gives a channel to every end cell at once
  (:func:`detection_values`).
* Those costs are negative wherever ``w_R P_R(i) > w_d d(l,i)``; maximising over simple
  paths is then a longest-path (prize-collecting) problem, NP-hard in general, and no
  cost transform preserves its argmax. Dijkstra runs on the costs shifted by the smallest
  constant ``M = max(0, max_arcs (w_R P_R(i) - w_d d(l,i)))``,
  ``c(l,i) = w_d d(l,i) + M - w_R P_R(i) >= 0``: per end cell ``f`` its channel ``mu_f``
  maximises ``J(mu) - M |mu|`` (``|mu|`` = number of arcs; on the uniform grid eq. (23)
  with ``w_d_eff = w_d + M / cell_m``, see :func:`detection_arc_costs`).
* The shift must not decide the goal: with ``M > 0`` every shifted arc reward is
  ``<= 0``, so the shifted objective gives observation cells no pull at all (only
  ``Delta P_S`` would move a sensor). ``kappa_f`` is therefore the argmax over the end
  cells of the *unshifted* value ``J(mu_f) = [J(mu_f) - M |mu_f|] + M |mu_f|``
  (:func:`detection_goal`), "stay" (``J = 0``) included.
* **When the shift leaves the argmax unchanged.** (a) ``M = 0`` -- if and only if
  ``w_R P_R(i) <= w_d d(l,i)`` on every arc, i.e. on the uniform grid
  ``w_R max P_R <= w_d cell_m``, in particular whenever no partially observed track is
  relevant (``P_R = 0``: pure coverage search) -- the choice is exactly the unshifted
  eq. (23) argmax over every cell and every simple channel. (b) In general, with
  ``(f*, mu*)`` the unshifted optimum, ``J(mu*) - M |mu*| <= J(mu_{f*}) - M |mu_{f*}|``,
  so the chosen channel is within ``M max(0, |mu*| - |mu_{f*}|)`` of the optimum and is
  optimal whenever ``mu*`` has no more arcs than ``mu_{f*}``. It falls short when the
  unshifted optimum threads extra observation cells whose ``w_R P_R`` exceeds ``w_d d``
  (sweeping a C-target cell by cell); the tests check (a), (b) and such a case by brute
  force. On ``paper.toml`` (``w_d cell_m = 0.01``) a UGV's C-target has some 30 cells,
  ``P_R = 1/c_j ~ 0.03``, so ``M > 0`` while a relevant partial track exists.
* With a given goal (:func:`detection_channel` with ``goal``), A* uses the heuristic
  ``h(n) = hops(n, kappa_f) * c_min`` with ``hops`` the Manhattan distance in cells (a
  lower bound on the number of arcs on the 4-neighbour grid) and ``c_min >= 0`` the
  smallest arc cost: admissible and consistent.

Pursuit channels use eq. (5) arc lengths with the Euclidean heuristic.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from agents import planner_kernels as _gk
from agents.decomposition import Decomposition, polyline_length_m
from agents.errors import NoChannel, PlanningError

__all__ = [
    "PlanningError",
    "NoChannel",
    "ArcRewards",
    "arc_rewards",
    "channel_reward",
    "detection_arc_costs",
    "DetectionValues",
    "detection_values",
    "detection_goal",
    "detection_channel",
    "astar_channel",
    "pursuit_channel",
    "shortest_channel",
    "channel_length_m",
]


def _cell_array(decomp: Decomposition, values: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (decomp.n_cells,):
        raise ValueError(f"{name}: expected shape ({decomp.n_cells},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values")
    return arr


# ---------------------------------------------------------------------- eq. (4)
@dataclass(frozen=True)
class ArcRewards:
    """Eq. (4) on both directions of every arc of G (CSR order: sorted by tail, head).

    Attributes
    ----------
    tail, head : (2E,) int, the directed arc ``tail -> head``
    d_m : (2E,) float, eq. (5) length
    delta_ps : (2E,) float, eq. (20) ``P_S(head) - P_S(tail)``
    reward : (2E,) float, eq. (4)
    """

    tail: np.ndarray
    head: np.ndarray
    d_m: np.ndarray
    delta_ps: np.ndarray
    reward: np.ndarray

    def as_dict(self) -> dict[tuple[int, int], float]:
        """``{(tail, head): R}`` for every directed arc."""
        return {(int(a), int(b)): float(r) for a, b, r in zip(self.tail, self.head, self.reward, strict=True)}


def arc_rewards(decomp: Decomposition, ps_cell: ArrayLike, p_r: ArrayLike, w_s: float, w_r: float,
                w_d: float) -> ArcRewards:
    """Sensing reward of every arc, eq. (4).

    Parameters
    ----------
    ps_cell : (C,) array
        ``P_S(X_l)``: probability of detection of unobserved tracks with this sensor at
        the centroid of cell ``l`` (the others fixed); ``dP_S`` follows by eq. (20).
    p_r : (C,) array
        ``P_R`` of each cell (eq. 21; 0 for void cells).
    w_s, w_r, w_d : float
        Weights of eq. (4).
    """
    ps = _cell_array(decomp, ps_cell, "ps_cell")
    pr = _cell_array(decomp, p_r, "p_r")
    tail, head, arc = decomp.directed_arcs
    d = decomp.arc_d_m[arc]
    dps = ps[head] - ps[tail]  # eq. (20)
    reward = w_s * dps + w_r * pr[head] - w_d * d  # eq. (4)
    return ArcRewards(tail=tail, head=head, d_m=d, delta_ps=dps, reward=reward)


def channel_reward(
    decomp: Decomposition, path: Sequence[int], ps_cell: ArrayLike, p_r: ArrayLike, w_s: float, w_r: float,
    w_d: float,
) -> float:
    """Total eq. (4) reward ``sum_{(l,i) in mu} R(l,i)`` of a channel (the eq. 23 objective)."""
    idx = np.asarray(list(path), dtype=np.int64)
    ps = _cell_array(decomp, ps_cell, "ps_cell")
    pr = _cell_array(decomp, p_r, "p_r")
    if idx.size < 2:
        return 0.0
    tail, head = idx[:-1], idx[1:]
    d = np.hypot(*(decomp.centroids[head] - decomp.centroids[tail]).T)
    return float(np.sum(w_s * (ps[head] - ps[tail]) + w_r * pr[head] - w_d * d))


# ---------------------------------------------------------------------- A*
def astar_channel(
    decomp: Decomposition, start: int, goal: int, arc_cost: np.ndarray, heuristic: np.ndarray
) -> list[int]:
    """A* on G with per-directed-arc costs.

    Parameters
    ----------
    start, goal : int
        Free cells.
    arc_cost : (2E,) array
        Non-negative cost of each directed arc in the CSR order of
        :attr:`Decomposition.directed_arcs`.
    heuristic : (C,) array
        Consistent lower bound on the cost-to-go to ``goal``.

    Returns
    -------
    list of int
        Cells from ``start`` to ``goal`` inclusive.

    Raises
    ------
    NoChannel
        If ``goal`` cannot be reached.
    """
    start, goal = int(start), int(goal)
    for name, k in (("start", start), ("goal", goal)):
        if not (0 <= k < decomp.n_cells) or not decomp.free[k]:
            raise NoChannel(f"{name} cell {k} is not a free cell", **{name: k})
    if decomp.component[start] != decomp.component[goal]:
        raise NoChannel(f"cells {start} and {goal} are in different components of G", start=start, goal=goal)
    if start == goal:
        return [start]
    indptr, nbr = decomp.adjacency_arrays
    path = _gk.astar(indptr, nbr, np.ascontiguousarray(arc_cost, dtype=float),
                     np.ascontiguousarray(heuristic, dtype=float), start, goal)
    if not len(path):
        raise NoChannel(f"no channel from cell {start} to cell {goal}", start=start, goal=goal)
    return [int(c) for c in path]


# ---------------------------------------------------------------------- detection, eq. (23)
def detection_arc_costs(decomp: Decomposition, p_r: ArrayLike, w_r: float, w_d: float) -> tuple[np.ndarray, float]:
    """Non-negative A* arc costs for the detection objective (module docstring).

    Returns
    -------
    cost : (2E,) array
        ``w_d d(l,i) + M - w_R P_R(i)`` per directed arc (CSR order), clipped at 0
        against round-off.
    shift : float
        ``M``: A* minimising ``cost`` maximises ``sum R - M |mu|``; on the uniform grid
        this is eq. (23) with ``w_d_eff = w_d + M / cell_m``.
    """
    pr = _cell_array(decomp, p_r, "p_r")
    _, head, arc = decomp.directed_arcs
    raw = w_d * decomp.arc_d_m[arc] - w_r * pr[head]
    shift = float(max(0.0, -raw.min())) if raw.size else 0.0
    return np.maximum(raw + shift, 0.0), shift


def _start_cell(decomp: Decomposition, start_cell: int) -> int:
    start_cell = int(start_cell)
    if not (0 <= start_cell < decomp.n_cells) or not decomp.free[start_cell]:
        raise NoChannel(f"start cell {start_cell} is not a free cell", start=start_cell)
    return start_cell


@dataclass(frozen=True)
class DetectionValues:
    """Channels of eq. (23) from ``start`` to every cell of G_i, and their values (one Dijkstra).

    Attributes
    ----------
    start : int, ``kappa_0`` (the sensor's cell; the empty channel "stay" ends there)
    shifted : (C,) float, ``max_mu [J(mu) - M |mu|]`` over channels to each cell
        (``-inf`` where unreachable); with ``M = 0`` the exact eq. (23) optimum per cell
    value : (C,) float, the *unshifted* eq. (23) value ``J`` of that maximising channel
        (``shifted + M * hops``); ``0`` at ``start`` ("stay")
    hops : (C,) int, its number of arcs ``|mu|`` (-1 where unreachable)
    parent : (C,) int, the predecessor of each cell on it (-1: none)
    shift : float, ``M`` of :func:`detection_arc_costs`
    """

    start: int
    shifted: np.ndarray
    value: np.ndarray
    hops: np.ndarray
    parent: np.ndarray
    shift: float

    def channel_to(self, goal: int) -> list[int]:
        """The maximising channel from ``start`` to ``goal`` (``[start]`` for "stay")."""
        goal = int(goal)
        if not np.isfinite(self.value[goal]):
            raise NoChannel(f"no channel from cell {self.start} to cell {goal}", start=self.start, goal=goal)
        path = [goal]
        while path[-1] != self.start:
            path.append(int(self.parent[path[-1]]))
        return path[::-1]


def detection_values(decomp: Decomposition, start_cell: int, ps_cell: ArrayLike, p_r: ArrayLike, w_s: float,
                     w_r: float, w_d: float) -> DetectionValues:
    """Eq. (23) channels from ``start_cell`` to every cell of G_i at once, and their values.

    For each end cell ``f`` the channel maximises
    ``J(mu) - M |mu| = w_S (P_S(f) - P_S(kappa_0)) - sum_{(l,i) in mu} (w_d d(l,i) + M - w_R P_R(i))``
    (eq. 4 summed, the ``Delta P_S`` part telescoped; ``M`` the shift of
    :func:`detection_arc_costs`): a shortest-path problem with non-negative costs, solved
    for every end cell by one Dijkstra from ``kappa_0`` (costs >= 0, so the shortest walk
    is a simple path and this is the maximum over all simple channels). ``value`` is the
    unshifted ``J`` of the same channel. With ``M = 0`` both are exactly eq. (23).
    """
    ps = _cell_array(decomp, ps_cell, "ps_cell")
    start = _start_cell(decomp, start_cell)
    cost, shift = detection_arc_costs(decomp, p_r, w_r, w_d)
    indptr, nbr = decomp.adjacency_arrays
    g, parent, h = _gk.dijkstra(indptr, nbr, np.ascontiguousarray(cost, dtype=float), start)
    reach = np.isfinite(g)
    shifted = np.where(reach, w_s * (ps - ps[start]) - g, -np.inf)
    shifted[start] = 0.0  # "stay": the empty channel
    value = np.where(reach, shifted + shift * h, -np.inf)
    return DetectionValues(start=start, shifted=shifted, value=value, hops=h,
                           parent=parent, shift=shift)


def detection_goal(decomp: Decomposition, start_cell: int, ps_cell: ArrayLike, p_r: ArrayLike, w_s: float,
                   w_r: float, w_d: float, candidates: ArrayLike | None = None) -> int:
    """``kappa_f`` of eq. (23): the end of the best channel over every reachable cell.

    ``kappa_f = argmax_f J(mu_f)``: the unshifted eq. (23) value (eq. 4 rewards summed) of
    the channel ``mu_f`` of :func:`detection_values` to each reachable cell of
    ``candidates`` (default: every cell) and of ``kappa_0`` itself ("stay", ``J = 0``,
    always a candidate). Observation cells compete by their reward like any cell. With
    ``M = 0`` this is exactly the eq. (23) argmax over every cell and simple channel; with
    ``M > 0`` it is within ``M (|mu*| - |mu_f*|)`` of it (module docstring). Ties -> stay,
    then the lowest index.
    """
    return _best_goal(detection_values(decomp, start_cell, ps_cell, p_r, w_s, w_r, w_d), decomp, candidates)


def _best_goal(vals: DetectionValues, decomp: Decomposition, candidates: ArrayLike | None) -> int:
    value = vals.value
    if candidates is not None:
        mask = np.zeros(decomp.n_cells, dtype=bool)
        cand = np.asarray(candidates)
        mask[np.flatnonzero(cand) if cand.dtype == bool else cand.astype(np.int64).reshape(-1)] = True
        mask[vals.start] = True
        value = np.where(mask, value, -np.inf)
    best = int(np.argmax(value))
    return vals.start if value[best] <= value[vals.start] else best


def detection_channel(
    decomp: Decomposition,
    start_cell: int,
    ps_cell: ArrayLike,
    p_r: ArrayLike,
    w_s: float,
    w_r: float,
    w_d: float,
    goal: int | None = None,
    candidates: ArrayLike | None = None,
) -> list[int]:
    """Detection-mode channel ``mu_d*`` of eq. (23).

    Without ``goal``: ``kappa_f`` of :func:`detection_goal` among ``candidates`` (default
    all; ``kappa_0`` -- "stay", ``[start_cell]`` -- always included) and its channel, from
    one Dijkstra. With ``goal``: the channel to it, by A* (the ``w_S Delta P_S`` part is
    then constant and dropped). The channel to its end cell maximises ``sum R - M |mu|``:
    exactly eq. (23) when the shift ``M`` of :func:`detection_arc_costs` is 0.

    Raises
    ------
    NoChannel
        If the start is not a free cell or ``goal`` is not reachable.
    """
    if goal is None:
        vals = detection_values(decomp, start_cell, ps_cell, p_r, w_s, w_r, w_d)
        return vals.channel_to(_best_goal(vals, decomp, candidates))
    cost, _ = detection_arc_costs(decomp, p_r, w_r, w_d)
    c_min = float(cost.min()) if cost.size else 0.0
    hops = np.abs(decomp.rows - decomp.rows[goal]) + np.abs(decomp.cols - decomp.cols[goal])
    return astar_channel(decomp, start_cell, goal, cost, hops * c_min)


# ---------------------------------------------------------------------- pursuit
def _endpoint_cells(decomp: Decomposition, start_xy: ArrayLike, goal_xy: ArrayLike) -> tuple[int, int]:
    s, g = decomp.cells_of(np.array([np.asarray(start_xy, float).reshape(2), np.asarray(goal_xy, float).reshape(2)]))
    if s < 0:
        raise NoChannel(f"start {tuple(np.asarray(start_xy, float).ravel())} is outside the AOI", start=start_xy)
    if g < 0:
        raise NoChannel(f"goal {tuple(np.asarray(goal_xy, float).ravel())} is outside the AOI", goal=goal_xy)
    return int(s), int(g)


def shortest_channel(decomp: Decomposition, start: int, goal: int) -> list[int]:
    """Shortest channel between two free cells with eq. (5) lengths, A* with the
    Euclidean (centroid distance) heuristic.

    Examples
    --------
    On an open 3 x 3 grid of 10 m cells, corner to corner takes four arcs (4-neighbours):

    >>> from agents.decomposition import Decomposition
    >>> d = Decomposition(30.0, 10.0, [], None, 5.0)
    >>> path = shortest_channel(d, 0, 8)
    >>> path[0], path[-1], len(path)
    (0, 8, 5)

    See Also
    --------
    pursuit_channel : the same between two points of the AOI.
    """
    _, _, arc = decomp.directed_arcs
    h = np.hypot(*(decomp.centroids - decomp.centroids[int(goal)]).T)
    return astar_channel(decomp, start, goal, decomp.arc_d_m[arc], h)


def pursuit_channel(decomp: Decomposition, start_xy: ArrayLike, goal_xy: ArrayLike) -> list[int]:
    """Pursuit-mode channel ``mu_p*``: the shortest obstacle-free channel from the cell
    of ``start_xy`` to the cell of the interception point ``goal_xy`` (points in
    non-free cells snap to the nearest free cell).

    Raises
    ------
    NoChannel
        If a point is outside the AOI or the cells are not connected.
    """
    s, g = _endpoint_cells(decomp, start_xy, goal_xy)
    return shortest_channel(decomp, s, g)


_PATH_CACHE_SIZE = 4096


def _cached_shortest_channel(decomp: Decomposition, start: int, goal: int) -> list[int]:
    cache: dict[tuple[int, int], list[int]] = decomp._cache.setdefault("pursuit_paths", {})
    key = (start, goal)
    path = cache.get(key)
    if path is None:
        path = shortest_channel(decomp, start, goal)
        if len(cache) >= _PATH_CACHE_SIZE:
            cache.pop(next(iter(cache)))  # FIFO eviction
        cache[key] = path
    return path


def channel_length_m(decomp: Decomposition, start_xy: ArrayLike, goal_xy: ArrayLike,
                     shortcut: bool = False) -> float:
    """Length ``L(p_P, delta)`` of the obstacle-free channel from ``start_xy`` to ``goal_xy``.

    The length of the waypoint polyline ``path_to_waypoints(mu, start_xy, goal_xy,
    shortcut)`` of the channel ``mu = pursuit_channel(decomp, start_xy, goal_xy)``
    (first centroid replaced by the start, last by the goal), i.e. the distance the
    pursuer will drive if it follows those waypoints. Channels are cached per
    ``(start cell, goal cell)`` on the decomposition (its graph never changes), so the
    repeated calls of the interception search cost one A* per new goal cell.

    Raises
    ------
    NoChannel
        If a point is outside the AOI or the cells are not connected.
    """
    s, g = _endpoint_cells(decomp, start_xy, goal_xy)
    path = _cached_shortest_channel(decomp, s, g)
    wps = decomp.path_to_waypoints(path, start_xy=start_xy, end_xy=goal_xy, shortcut=shortcut)
    return polyline_length_m(wps)
