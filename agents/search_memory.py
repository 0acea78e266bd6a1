"""Search memory: where may the targets no sensor has detected yet be now? (strategy ``paper-memory``)

The paper's P_S (eqs. 18-20) integrates a leg model against a *static* f_p, uniform over
free space: it does not change with time, so the method keeps no memory of where the
network has looked, and a sensor whose best cell is its own stays there for good. This
module replaces f_p by a belief that evolves: the undetected-target intensity ``u`` of a
PHD filter (Mahler 2003), on the f_p lattice and over heading bins, driven by the
scenario's own target model (paper Sec. II, eqs. 2-3, and Sec. IV):

* **births** -- targets enter on the scenario's entry edge(s) as its arrival model says
  (:func:`expected_arrivals`: all ``count`` at t = 0, or target 0 at t = 0 and then a
  Poisson process of rate ``arrival_rate_per_s`` until ``count`` have come), spread
  uniformly over the lattice points of the edge (``"any"``: a quarter on each edge), with
  headings uniform within ``entry_heading_spread_rad`` of the inward normal;
* **motion** -- the Markov model of ``sim.targets``: a target keeps its heading and moves
  at the mean speed ``(v_min + v_max) / 2``; it maneuvers at rate ``1 / E[Delta t_j]``
  (the mean of ``maneuver_interval_s``), drawing a new heading uniformly within
  ``turn_max_rad`` of the old one and inside the half-circle of positive dot product with
  its entry normal (so it crosses the AOI). Mass moves between neighbouring lattice points
  by a first-order upwind scheme (mass-conserving and positive; its numerical diffusion,
  at most ``h v dt / 4`` per axis and step, stands in for the spread of speeds). Mass that
  runs into an obstacle or a wall of ``exit = "far"`` stays and maneuvers (the targets'
  forced maneuver); mass that crosses an open AOI edge leaves (the target escaped);
* **negative information** -- a target inside a sensor's FOV disk is detected with
  ``p_d`` per scan, and a detected target is a track, no longer an undetected one, so
  every scan multiplies ``u`` inside every counted FOV by ``1 - p_d`` (the PHD update's
  missed-detection term). Where the network looked recently, ``u`` is small; where it has
  not looked for a while, targets may have walked in, and ``u`` grows back.

:meth:`SearchMemory.weights` is ``u`` summed over headings and normalised: the f_p that
``paper-memory`` hands to :func:`agents.coverage.cell_gains` in place of the uniform one.
The coverage maths is the paper's; only f_p changes. Every parameter comes from the
scenario (entry, speeds, maneuver law, p_d, arrivals, edges): nothing is tuned.

Approximations, each written where it is made: the allowed half-circle is taken about the
entry edge's normal rather than each target's own initial heading (they differ by at most
``entry_heading_spread_rad``); one speed (the mean) per heading; ``HEADING_BINS`` bins.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents import search_memory_kernels as _mk
from agents.errors import SearchMemoryError
from agents.inputs import free_points_for
from protocol.scenario import Scenario

FloatArray = NDArray[np.float64]

HEADING_BINS = 9         # over the half-circle of allowed headings: pi/9 = 20 deg each, one centred on the normal
MAX_FLOW = 0.5           # upwind sub-step: at most this fraction of a point's mass leaves it per sub-step
EDGE_MARGIN_FRAC = 0.05  # births away from the corners, as sim.targets.spawn_targets places them

# lattice classes around a point: free, reflecting (obstacle, wall), absorbing (outside an open edge)
_FREE, _REFLECT, _ABSORB = 1, 0, 2
_EDGE_NORMAL_RAD = {"west": 0.0, "south": 0.5 * math.pi, "east": math.pi, "north": -0.5 * math.pi}  # inward
_EDGES = ("west", "east", "south", "north")


def expected_arrivals(t_s: float, count: int, rate_per_s: float) -> float:
    """Expected number of targets that have entered by ``t_s`` (the arrival model of ``sim.node.arrival_times``).

    ``rate_per_s = 0``: all ``count`` at t = 0. Otherwise target 0 at t = 0 and then a
    Poisson process of that rate, stopped after ``count``: ``1 + E[min(N, count - 1)]``
    with ``N ~ Poisson(rate t)``, i.e. ``1 + sum_{j=1}^{count-1} P(N >= j)``.

    >>> expected_arrivals(-1.0, 3, 0.0), expected_arrivals(0.0, 3, 0.0)
    (0.0, 3.0)
    >>> round(expected_arrivals(1e6, 5, 0.05), 9)
    5.0
    """
    if t_s < 0 or count <= 0:
        return 0.0
    if rate_per_s <= 0:
        return float(count)
    lam = rate_per_s * t_s
    # P(N >= j) = 1 - P(N <= j - 1), by the Poisson pmf recurrence
    pmf, cdf, total = math.exp(-lam), 0.0, 1.0
    for j in range(1, count):
        cdf += pmf
        total += max(0.0, 1.0 - cdf)
        pmf *= lam / j
    return total


def heading_bins(n: int = HEADING_BINS) -> FloatArray:
    """Bin centres over the open half-circle ``(-pi/2, pi/2)`` about an entry normal."""
    return np.asarray(-0.5 * math.pi + (np.arange(n) + 0.5) * math.pi / n, dtype=float)


def maneuver_matrix(turn_max_rad: float, n: int = HEADING_BINS) -> FloatArray:
    """``M[b, c]``: probability that a maneuver from heading bin ``b`` lands in bin ``c``.

    The new heading is uniform on ``[th_b - turn_max, th_b + turn_max]`` intersected with the
    half-circle (``sim.targets.allowed_heading_interval``); bin ``c`` gets the share of that
    interval it covers.
    """
    c = heading_bins(n)
    w = math.pi / n
    lo_c, hi_c = c - 0.5 * w, c + 0.5 * w
    M = np.zeros((n, n))
    for b in range(n):
        lo = max(c[b] - turn_max_rad, -0.5 * math.pi)
        hi = min(c[b] + turn_max_rad, 0.5 * math.pi)
        M[b] = np.clip(np.minimum(hi, hi_c) - np.maximum(lo, lo_c), 0.0, None)
        M[b] /= M[b].sum()
    return M


class SearchMemory:
    """The undetected-target intensity ``u[entry, heading, row, col]`` of a scenario (module docstring).

    Examples
    --------
    >>> from protocol.scenario import load
    >>> mem = SearchMemory(load("deploy/scenarios/paper.toml"))
    >>> mem.advance(0.0, np.empty((0, 3)))
    >>> round(mem.mass(), 9)          # the three targets have entered, on the west edge
    3.0
    >>> bool(mem.weights()[mem.points[:, 0] < 5].sum() > 0.999)
    True
    >>> mem.advance(60.0, np.empty((0, 3)))
    >>> 15 < float(mem.weights() @ mem.points[:, 0]) < 30   # heading east at about 0.5 m/s, less the turns
    True
    """

    def __init__(self, scenario: Scenario) -> None:
        self.points, _ = free_points_for(scenario)
        L = scenario.aoi.size_m
        n = max(int(math.ceil(L / scenario.planner.ps_spacing_m - 1e-9)), 1)
        self.n, self.step = n, L / n
        self.col = np.minimum((self.points[:, 0] / self.step).astype(np.int64), n - 1)
        self.row = np.minimum((self.points[:, 1] / self.step).astype(np.int64), n - 1)
        free = np.zeros((n, n), dtype=bool)
        free[self.row, self.col] = True
        # each point's coordinates at its lattice place, NaN where there is no point (NaN is inside no disk)
        self._gx = np.full((n, n), np.nan)
        self._gy = np.full((n, n), np.nan)
        self._gx[self.row, self.col] = self.points[:, 0]
        self._gy[self.row, self.col] = self.points[:, 1]
        tg = scenario.targets
        absorb = dict.fromkeys(_EDGES, True)
        if tg.exit == "far":  # walls just outside the two lateral edges (sim.node.side_walls)
            for side in (("south", "north") if tg.entry in ("west", "east") else ("west", "east")):
                absorb[side] = False
        # the class of each lattice point and of a one-point ring around the AOI
        cls = np.full((n + 2, n + 2), _REFLECT, dtype=np.int8)
        cls[1:-1, 1:-1] = np.where(free, _FREE, _REFLECT)
        for side, sl in (("west", (slice(1, -1), 0)), ("east", (slice(1, -1), -1)),
                         ("south", (0, slice(1, -1))), ("north", (-1, slice(1, -1)))):
            if absorb[side]:
                cls[sl] = _ABSORB
        self._cls, self._free = cls, free
        self.entries = _EDGES if tg.entry == "any" else (tg.entry,)
        bins = heading_bins()
        # world heading of every (entry, bin) slice, and its velocity at the mean speed
        world = np.array([[_EDGE_NORMAL_RAD[e] + b for b in bins] for e in self.entries])
        v = 0.5 * (tg.v_min_mps + tg.v_max_mps)
        self._vx, self._vy = v * np.cos(world), v * np.sin(world)
        self._M = maneuver_matrix(tg.turn_max_rad)
        self.maneuver_rate_per_s = 1.0 / (0.5 * (tg.maneuver_interval_s[0] + tg.maneuver_interval_s[1]))
        self.p_d = scenario.sensing.p_d
        self.scan_s = scenario.game.dt_s
        self.count, self.rate = tg.count, tg.arrival_rate_per_s
        self._birth = self._birth_pattern(L, bins, tg.entry_heading_spread_rad)
        self.u = np.zeros((len(self.entries), len(bins), n, n))
        self.t_s: float | None = None

    # ------------------------------------------------------------------ set-up
    def _birth_pattern(self, L: float, bins: FloatArray, spread_rad: float) -> FloatArray:
        """Where and how one arriving target is: the free lattice points of its edge, the bins of its spread."""
        lo, hi = EDGE_MARGIN_FRAC * L, (1.0 - EDGE_MARGIN_FRAC) * L
        c = (np.arange(self.n) + 0.5) * self.step
        inner = (c >= lo - 0.5 * self.step) & (c <= hi + 0.5 * self.step)
        # heading uniform on [-spread, spread]: each bin's share of that interval (spread 0: the centre bin)
        w = math.pi / len(bins)
        share = np.clip(np.minimum(spread_rad, bins + 0.5 * w) - np.maximum(-spread_rad, bins - 0.5 * w), 0.0, None)
        share = share / share.sum() if share.sum() > 0 else (np.abs(bins) == np.abs(bins).min()).astype(float)
        out = np.zeros((len(self.entries), len(bins), self.n, self.n))
        for k, e in enumerate(self.entries):
            m = np.zeros((self.n, self.n), dtype=bool)
            if e == "west":
                m[:, 0] = inner
            elif e == "east":
                m[:, -1] = inner
            elif e == "south":
                m[0, :] = inner
            else:
                m[-1, :] = inner
            m &= self._free
            if not m.any():
                raise SearchMemoryError(f"no free lattice point on the {e} edge for arrivals", name="entry", value=e)
            out[k] = share[:, None, None] * (m / (m.sum() * len(self.entries)))[None, :, :]
        return out

    # ------------------------------------------------------------------ time
    def advance(self, t_s: float, fovs: ArrayLike) -> None:
        """Bring ``u`` to time ``t_s``: motion since the last call, births, then the scans.

        ``fovs``: (N, 3) rows ``[x, y, r]``, the FOV disks that scanned (the counted network
        X of the planner, this sensor included); one scan per ``game.dt_s`` since the last call.
        """
        disks = np.asarray(fovs, dtype=float).reshape(-1, 3)
        if self.t_s is None:
            dt, born, scans = 0.0, expected_arrivals(t_s, self.count, self.rate), 1
        else:
            if t_s < self.t_s:
                raise SearchMemoryError(f"time went back: {t_s} s after {self.t_s} s", name="t_s", value=t_s)
            dt = t_s - self.t_s
            born = expected_arrivals(t_s, self.count, self.rate) - expected_arrivals(self.t_s, self.count, self.rate)
            scans = max(1, round(dt / self.scan_s)) if dt > 0 else 0
        if dt > 0:
            self._move(dt)
        if born > 0:
            self.u += born * self._birth
        if scans and len(disks):
            # each seen point's u multiplied once by the same factor, as indexing by its (row, col) did
            self.u[:, :, self._seen_grid(disks)] *= (1.0 - self.p_d) ** scans
        self.t_s = t_s

    def in_view(self, disks: ArrayLike) -> NDArray[np.bool_]:
        """Which lattice points (``self.points`` order) lie inside at least one disk ``[x, y, r]``.

        A point ``p`` is inside disk ``d`` when ``(p_x - d_x)^2 + (p_y - d_y)^2 <= d_r^2``, computed in
        float64 exactly so for every pair that can pass (:meth:`_seen_grid`).
        """
        return np.asarray(self._seen_grid(disks)[self.row, self.col])

    def _seen_grid(self, disks: ArrayLike) -> NDArray[np.bool_]:
        """:meth:`in_view` on the ``(row, col)`` lattice (False off the free points).

        The lattice is regular (column ``c`` at ``x = (c + 1/2) h``), so the points that can lie in a
        disk are those of the index window of its bounding box, widened by one point on each side so
        that rounding cannot leave out a point the float64 test would accept; every point in a window
        takes the same test as in a dense ``points x disks`` array, with the same operands, so the mask
        is the dense test's. One window per disk, compiled (:func:`agents.search_memory_kernels.seen_grid`);
        a disk with a non-finite value tests every point. The tests compare it with the dense test.
        """
        d = np.asarray(disks, dtype=float).reshape(-1, 3)
        if not len(d):
            return np.zeros((self.n, self.n), dtype=bool)
        return np.asarray(_mk.seen_grid(self._gx, self._gy, np.ascontiguousarray(d), float(self.step)))

    def _move(self, dt: float) -> None:
        """The motion of ``u`` over ``dt`` (module docstring): first-order upwind sub-steps and the
        maneuvers, compiled (:func:`agents.search_memory_kernels.move`, the same operations in the
        same order as the numpy form it replaced, so the same ``u`` bit for bit)."""
        h = self.step
        fx, fy = np.abs(self._vx) * dt / h, np.abs(self._vy) * dt / h   # upwind fractions per slice
        subs = max(1, math.ceil(float((fx + fy).max()) / MAX_FLOW))
        fx, fy = fx / subs, fy / subs
        q = 1.0 - math.exp(-self.maneuver_rate_per_s * dt / subs)     # share that maneuvers per sub-step
        self.u = _mk.move(np.ascontiguousarray(self.u), self._cls, fx, fy, self._vx, self._vy, self._M, q, subs)

    # ------------------------------------------------------------------ read-outs
    def intensity(self) -> FloatArray:
        """``u`` summed over headings, at ``self.points`` (expected undetected targets per lattice point)."""
        return np.asarray(self.u.sum(axis=(0, 1))[self.row, self.col], dtype=float)

    def mass(self) -> float:
        """Expected number of targets in the AOI that no sensor has detected."""
        return float(self.u.sum())

    def weights(self) -> FloatArray | None:
        """f_p for P_S: :meth:`intensity` normalised; None while there is no mass (use the uniform f_p)."""
        w = self.intensity()
        tot = float(w.sum())
        if not tot > 1e-12:
            return None
        return np.asarray(w / tot, dtype=float)

    def checkpoint_state(self) -> dict[str, object]:
        """Everything :meth:`advance` depends on (what ``protocol.checkpoint`` saves, every tick).

        ``u`` goes as a copy of the array (``protocol.checkpoint`` stores an array as its bytes):
        as nested lists its 3,600 floats cost a sensor process 1 ms a tick."""
        return {"t_s": self.t_s, "u": self.u.copy()}

    def restore_checkpoint_state(self, state: dict[str, object]) -> None:
        """Restore what :meth:`checkpoint_state` returned."""
        u = np.asarray(state["u"], dtype=float)
        if u.shape != self.u.shape:
            raise SearchMemoryError(f"checkpoint shape {u.shape} does not match {self.u.shape}", name="u",
                                    value=u.shape)
        t = state["t_s"]
        self.t_s = None if t is None else float(t)  # type: ignore[arg-type]
        self.u = u
