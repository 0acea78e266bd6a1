"""Ground-truth Markov motion of the targets (paper Sec. II, eqs. 2-3; Sec. IV).

Each target moves with a piecewise-constant heading and speed.  At random
instants ``t_j`` (intervals ``Delta t_j`` drawn from a user-defined law) it draws
a new heading and speed; in between, its position follows eq. (3)::

    p(t) = p_j + v_j (t - t_j) [cos th_j, sin th_j],   t_j <= t < t_{j+1}.

Heading law (Sec. IV): the new heading is uniform on the intersection of
``[th_{j-1} - turn_max, th_{j-1} + turn_max]`` with the half-circle of headings
whose velocity has a positive dot product with the initial velocity, so that
targets traverse the AOI.  Speed is uniform on ``[v_min, v_max]``.

Obstacles (ground targets cannot cross them): before a target covers a straight
sub-step it checks the segment against the obstacles.  If the segment touches an
obstacle the target makes a *forced maneuver*: it draws up to
``TargetParams.forced_tries`` headings uniformly from the same allowed interval
and takes the first whose segment clears; if none clears it scans a
deterministic grid of ``TargetParams.forced_grid`` headings over the allowed
interval, nearest to the current heading first; if none clears it waits (does
not move) for the rest of that sub-step and tries again next step.  A forced
maneuver changes the heading only (speed and the scheduled maneuver instant are
kept) and is recorded as a leg with ``forced=True``.  A target therefore never
touches an obstacle (closed sets), provided it starts outside them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from sim.errors import TargetError

__all__ = [
    "TargetError",
    "TargetParams",
    "TargetLeg",
    "MarkovTarget",
    "allowed_heading_interval",
    "prepare_obstacles",
    "spawn_targets",
    "step_targets",
]

_EDGE_NORMAL_RAD = {"west": 0.0, "south": 0.5 * math.pi, "east": math.pi, "north": -0.5 * math.pi}
# Keep sampled headings strictly inside the open half-circle (dot product > 0).
_HALF_CIRCLE_MARGIN_RAD = 1e-9


def _wrap_rad(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class TargetParams:
    """Parameters of the Markov motion law (eqs. 2-3).

    Parameters
    ----------
    v_min_mps, v_max_mps : float
        Speed is uniform on ``[v_min_mps, v_max_mps]`` at every maneuver.
    maneuver_interval_s : tuple of float
        Without ``maneuver_interval_pmf``: ``(lo, hi)`` and ``Delta t_j ~ U[lo, hi]``
        (``lo == hi`` gives a constant interval).  With a pmf: the support of a
        discrete law.  All values must be > 0.
    turn_max_rad : float
        Largest heading change at a maneuver, in ``(0, pi]``.
    maneuver_interval_pmf : tuple of float or None
        Probabilities of the discrete support ``maneuver_interval_s`` (sum 1).
    forced_tries : int
        Random headings tried by a forced (obstacle) maneuver before the grid scan.
    forced_grid : int
        Size of the deterministic heading grid scanned after the random tries.
    """

    v_min_mps: float
    v_max_mps: float
    maneuver_interval_s: tuple[float, ...]
    turn_max_rad: float = 0.5 * math.pi
    maneuver_interval_pmf: tuple[float, ...] | None = None
    forced_tries: int = 16
    forced_grid: int = 33

    def __post_init__(self) -> None:
        if not (math.isfinite(self.v_min_mps) and math.isfinite(self.v_max_mps)):
            raise TargetError("speeds must be finite", name="v_max_mps", value=(self.v_min_mps, self.v_max_mps))
        if not 0.0 <= self.v_min_mps <= self.v_max_mps:
            raise TargetError(f"need 0 <= v_min_mps <= v_max_mps, got {self.v_min_mps}, {self.v_max_mps}",
                              name="v_min_mps", value=(self.v_min_mps, self.v_max_mps))
        if not 0.0 < self.turn_max_rad <= math.pi:
            raise TargetError(f"turn_max_rad must be in (0, pi], got {self.turn_max_rad}",
                              name="turn_max_rad", value=self.turn_max_rad)
        iv = tuple(float(v) for v in self.maneuver_interval_s)
        object.__setattr__(self, "maneuver_interval_s", iv)
        if not iv or not all(math.isfinite(v) and v > 0.0 for v in iv):
            raise TargetError(f"maneuver_interval_s must be positive finite values, got {iv}",
                              name="maneuver_interval_s", value=iv)
        if self.maneuver_interval_pmf is None:
            if len(iv) != 2 or iv[0] > iv[1]:
                raise TargetError(f"maneuver_interval_s must be (lo, hi) with lo <= hi, got {iv}",
                                  name="maneuver_interval_s", value=iv)
        else:
            pmf = tuple(float(p) for p in self.maneuver_interval_pmf)
            object.__setattr__(self, "maneuver_interval_pmf", pmf)
            if len(pmf) != len(iv) or any(p < 0.0 for p in pmf) or abs(sum(pmf) - 1.0) > 1e-9:
                raise TargetError("maneuver_interval_pmf must be non-negative, sum to 1, match maneuver_interval_s",
                                  name="maneuver_interval_pmf")
        if self.forced_tries < 0 or self.forced_grid < 0:
            raise TargetError("forced_tries and forced_grid must be >= 0", name="forced_tries")

    def draw_interval_s(self, rng: np.random.Generator) -> float:
        """Draw one maneuver interval ``Delta t_j``."""
        if self.maneuver_interval_pmf is None:
            lo, hi = self.maneuver_interval_s
            return float(rng.uniform(lo, hi)) if hi > lo else lo
        k = int(rng.choice(len(self.maneuver_interval_s), p=self.maneuver_interval_pmf))
        return self.maneuver_interval_s[k]

    def draw_speed_mps(self, rng: np.random.Generator) -> float:
        """Draw one speed, uniform on ``[v_min_mps, v_max_mps]``."""
        return float(rng.uniform(self.v_min_mps, self.v_max_mps))


def allowed_heading_interval(heading_rad: float, initial_heading_rad: float,
                             turn_max_rad: float) -> tuple[float, float]:
    """Interval of headings allowed at the next maneuver (Sec. IV).

    Returns ``(lo, hi)`` in absolute radians (``lo <= hi``, not wrapped): the
    intersection of ``[heading - turn_max, heading + turn_max]`` with the open
    half-circle ``|th - th0| < pi/2`` (positive dot product with the initial
    velocity).  For ``turn_max <= pi`` and a current heading inside the
    half-circle the intersection is one non-empty interval.
    """
    phi = _wrap_rad(heading_rad - initial_heading_rad)
    half = 0.5 * math.pi - _HALF_CIRCLE_MARGIN_RAD
    phi = min(max(phi, -half), half)
    lo = max(phi - turn_max_rad, -half)
    hi = min(phi + turn_max_rad, half)
    return initial_heading_rad + lo, initial_heading_rad + hi


def prepare_obstacles(obstacles: Sequence[np.ndarray]) -> BaseGeometry | None:
    """Union of the convex obstacle polygons, prepared for fast predicates.

    Parameters
    ----------
    obstacles : sequence of (V, 2) arrays
        Convex vertex arrays (CCW) in the AOI frame.

    Returns
    -------
    shapely geometry or None
        ``None`` when there are no obstacles.
    """
    if len(obstacles) == 0:
        return None
    polys = [shapely.Polygon(np.asarray(o, dtype=float)) for o in obstacles]
    geom = shapely.union_all(polys)
    shapely.prepare(geom)
    return geom


@dataclass(frozen=True)
class TargetLeg:
    """One leg of eq. (3): the Markov motion parameters ``M_j`` and when they start."""

    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    forced: bool = False


@dataclass(eq=False)
class MarkovTarget:
    """A target with piecewise-constant heading and speed (eqs. 2-3).

    Attributes
    ----------
    target_id : int
    params : TargetParams
    x_m, y_m, heading_rad, speed_mps : float
        Current state.
    initial_heading_rad : float
        Heading at ``t0``; every later heading keeps a positive dot product with it.
    t_s : float
        Target clock (time of the current state).
    next_maneuver_t_s : float
        Scheduled instant ``t_{j+1}`` of the next maneuver.
    legs : list of TargetLeg
        Every maneuver point (scheduled and forced), starting with the spawn.
    waiting : bool
        True if the last step ended blocked by an obstacle (target did not move).
    """

    target_id: int
    params: TargetParams
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    t_s: float
    next_maneuver_t_s: float
    initial_heading_rad: float
    legs: list[TargetLeg] = field(default_factory=list)
    waiting: bool = False

    @classmethod
    def create(
        cls,
        target_id: int,
        params: TargetParams,
        x_m: float,
        y_m: float,
        heading_rad: float,
        rng: np.random.Generator,
        t0_s: float = 0.0,
        speed_mps: float | None = None,
    ) -> MarkovTarget:
        """Start a target at ``(x_m, y_m)`` with ``heading_rad`` at ``t0_s``.

        The speed is drawn (unless given) and then the first interval.
        """
        heading = _wrap_rad(float(heading_rad))
        speed = params.draw_speed_mps(rng) if speed_mps is None else float(speed_mps)
        dt = params.draw_interval_s(rng)
        tgt = cls(
            target_id=int(target_id),
            params=params,
            x_m=float(x_m),
            y_m=float(y_m),
            heading_rad=heading,
            speed_mps=speed,
            t_s=float(t0_s),
            next_maneuver_t_s=float(t0_s) + dt,
            initial_heading_rad=heading,
        )
        tgt.legs.append(TargetLeg(tgt.t_s, tgt.x_m, tgt.y_m, heading, speed, False))
        return tgt

    @property
    def velocity_mps(self) -> tuple[float, float]:
        """Current velocity (zero while waiting at an obstacle)."""
        if self.waiting:
            return 0.0, 0.0
        return self.speed_mps * math.cos(self.heading_rad), self.speed_mps * math.sin(self.heading_rad)

    def position_at(self, t_s: float) -> tuple[float, float]:
        """Eq. (3) evaluated from the recorded legs, for ``legs[0].t_s <= t_s <= self.t_s``.

        Exact when the target never waited at an obstacle.
        """
        times = [leg.t_s for leg in self.legs]
        j = max(0, int(np.searchsorted(times, t_s, side="right")) - 1)
        leg = self.legs[j]
        d = leg.speed_mps * (t_s - leg.t_s)
        return leg.x_m + d * math.cos(leg.heading_rad), leg.y_m + d * math.sin(leg.heading_rad)

    # --- motion ---------------------------------------------------------------

    def _maneuver(self, rng: np.random.Generator) -> None:
        """Scheduled maneuver at ``t_j``: new heading, speed and interval."""
        lo, hi = allowed_heading_interval(self.heading_rad, self.initial_heading_rad, self.params.turn_max_rad)
        self.heading_rad = _wrap_rad(float(rng.uniform(lo, hi)))
        self.speed_mps = self.params.draw_speed_mps(rng)
        self.next_maneuver_t_s = self.t_s + self.params.draw_interval_s(rng)
        self.legs.append(TargetLeg(self.t_s, self.x_m, self.y_m, self.heading_rad, self.speed_mps, False))

    def _segments_clear(self, headings: np.ndarray, length_m: float, obstacles: BaseGeometry) -> np.ndarray:
        ex = self.x_m + length_m * np.cos(headings)
        ey = self.y_m + length_m * np.sin(headings)
        coords = np.empty((headings.size, 2, 2))
        coords[:, 0, 0] = self.x_m
        coords[:, 0, 1] = self.y_m
        coords[:, 1, 0] = ex
        coords[:, 1, 1] = ey
        clear: np.ndarray = ~shapely.intersects(obstacles, shapely.linestrings(coords))
        return clear

    def _forced_maneuver(self, length_m: float, rng: np.random.Generator, obstacles: BaseGeometry) -> bool:
        """Pick a heading whose segment of ``length_m`` clears the obstacles.

        Returns False (heading unchanged) if no allowed heading clears.
        """
        lo, hi = allowed_heading_interval(self.heading_rad, self.initial_heading_rad, self.params.turn_max_rad)
        chosen: float | None = None
        if self.params.forced_tries > 0:
            cand = rng.uniform(lo, hi, size=self.params.forced_tries)
            ok = np.flatnonzero(self._segments_clear(cand, length_m, obstacles))
            if ok.size:
                chosen = float(cand[ok[0]])
        if chosen is None and self.params.forced_grid > 0:
            grid = np.linspace(lo, hi, self.params.forced_grid)
            # nearest to the current heading first; stable sort keeps grid order on ties
            here = self.initial_heading_rad + _wrap_rad(self.heading_rad - self.initial_heading_rad)
            grid = grid[np.argsort(np.abs(grid - here), kind="stable")]
            ok = np.flatnonzero(self._segments_clear(grid, length_m, obstacles))
            if ok.size:
                chosen = float(grid[ok[0]])
        if chosen is None:
            return False
        self.heading_rad = _wrap_rad(chosen)
        self.legs.append(TargetLeg(self.t_s, self.x_m, self.y_m, self.heading_rad, self.speed_mps, True))
        return True

    def _advance(self, h_s: float, rng: np.random.Generator, obstacles: BaseGeometry | None) -> None:
        """Move straight for ``h_s`` seconds (no scheduled maneuver inside)."""
        d = self.speed_mps * h_s
        if d <= 0.0:
            return
        nx = self.x_m + d * math.cos(self.heading_rad)
        ny = self.y_m + d * math.sin(self.heading_rad)
        if obstacles is not None and obstacles.intersects(shapely.LineString([(self.x_m, self.y_m), (nx, ny)])):
            if not self._forced_maneuver(d, rng, obstacles):
                self.waiting = True
                return
            nx = self.x_m + d * math.cos(self.heading_rad)
            ny = self.y_m + d * math.sin(self.heading_rad)
        self.x_m, self.y_m = nx, ny

    def step(self, dt_s: float, rng: np.random.Generator, obstacles_prepared: BaseGeometry | None = None) -> None:
        """Advance the target by ``dt_s`` seconds (eq. 3), maneuvering at every ``t_j`` inside.

        Parameters
        ----------
        dt_s : float
            Step length (> 0).
        rng : numpy.random.Generator
            Source of the maneuver draws.
        obstacles_prepared : shapely geometry or None
            Obstacles (see `prepare_obstacles`); ``None`` for open space.
        """
        if not dt_s > 0.0:
            raise TargetError(f"dt_s must be > 0, got {dt_s}", name="dt_s", value=dt_s)
        t_end = self.t_s + dt_s
        self.waiting = False
        while self.t_s < t_end:
            t_next = min(t_end, self.next_maneuver_t_s)
            self._advance(t_next - self.t_s, rng, obstacles_prepared)
            self.t_s = t_next
            if self.t_s >= self.next_maneuver_t_s:
                self._maneuver(rng)


def step_targets(
    targets: Sequence[MarkovTarget],
    dt_s: float,
    rng: np.random.Generator | Sequence[np.random.Generator],
    obstacles_prepared: BaseGeometry | None = None,
) -> None:
    """Step many targets; same draws, in the same order, as calling ``step`` on each in turn.

    Targets with no maneuver inside the step and a clear straight segment are
    moved in one vectorised pass (one shapely call for all segments); the rest
    go through `MarkovTarget.step` in list order.  Only the slow path draws
    random numbers, so the RNG stream equals the sequential one.

    ``rng`` is one generator shared by all targets, or one per target (same
    order as ``targets``): with one stream per target, a target's path depends on
    its own stream and the obstacles alone, not on which other targets are still
    active (paired seeds, docs/architecture.md rule 11).
    """
    n = len(targets)
    if n == 0:
        return
    rngs = [rng] * n if isinstance(rng, np.random.Generator) else list(rng)
    if len(rngs) != n:
        raise TargetError(f"got {len(rngs)} generators for {n} targets")
    if not dt_s > 0.0:
        raise TargetError(f"dt_s must be > 0, got {dt_s}", name="dt_s", value=dt_s)
    st = np.array([(t.x_m, t.y_m, t.heading_rad, t.speed_mps, t.t_s, t.next_maneuver_t_s) for t in targets])
    x, y, h, s, t0, tn = st.T
    t_end = t0 + dt_s
    fast = tn > t_end
    d = s * (t_end - t0)  # same arithmetic as MarkovTarget._advance
    nx = x + d * np.cos(h)
    ny = y + d * np.sin(h)
    if obstacles_prepared is not None:
        idx = np.flatnonzero(fast & (d > 0.0))
        if idx.size:
            coords = np.stack([np.stack([x[idx], y[idx]], -1), np.stack([nx[idx], ny[idx]], -1)], axis=1)
            hit = shapely.intersects(obstacles_prepared, shapely.linestrings(coords))
            fast[idx[hit]] = False
    for i in range(n):
        tg = targets[i]
        if fast[i]:
            tg.waiting = False
            if d[i] > 0.0:
                tg.x_m = float(nx[i])
                tg.y_m = float(ny[i])
            tg.t_s = float(t_end[i])
        else:
            tg.step(dt_s, rngs[i], obstacles_prepared)


def spawn_targets(
    n: int,
    params: TargetParams,
    aoi_size_m: float,
    entry: str | Sequence[tuple[float, float, float]],
    obstacles: Sequence[np.ndarray] | BaseGeometry | None,
    rng: np.random.Generator,
    *,
    t0_s: float = 0.0,
    heading_spread_rad: float = 0.25 * math.pi,
    edge_margin_frac: float = 0.05,
    max_tries: int = 1000,
) -> list[MarkovTarget]:
    """Create ``n`` targets entering the AOI at ``t0_s``.

    Parameters
    ----------
    n : int
        Number of targets (ids ``0 .. n-1``).
    params : TargetParams
    aoi_size_m : float
        Side ``L`` of the AOI ``[0, L]^2``.
    entry : {'west', 'east', 'south', 'north'} or sequence of (x, y, heading)
        An AOI edge (positions uniform along the edge, away from the corners by
        ``edge_margin_frac * L``, headings uniform within ``+-heading_spread_rad``
        of the inward normal), or explicit start states (``len == n``).
    obstacles : sequence of (V, 2) arrays, prepared geometry or None
        Start points are rejection-sampled outside (not touching) the obstacles.
    rng : numpy.random.Generator

    Returns
    -------
    list of MarkovTarget

    Raises
    ------
    TargetError
        Unknown edge, wrong number of explicit states, or a start point in an obstacle.
    """
    geom = obstacles if (obstacles is None or isinstance(obstacles, BaseGeometry)) else prepare_obstacles(obstacles)
    L = float(aoi_size_m)

    def blocked(px: float, py: float) -> bool:
        return geom is not None and geom.intersects(shapely.Point(px, py))

    out: list[MarkovTarget] = []
    if isinstance(entry, str):
        if entry not in _EDGE_NORMAL_RAD:
            raise TargetError(f"entry must be one of {sorted(_EDGE_NORMAL_RAD)} or a list of (x, y, heading), "
                              f"got {entry!r}", name="entry", value=entry)
        normal = _EDGE_NORMAL_RAD[entry]
        lo, hi = edge_margin_frac * L, (1.0 - edge_margin_frac) * L
        for j in range(n):
            for _ in range(max_tries):
                u = float(rng.uniform(lo, hi))
                px, py = {"west": (0.0, u), "east": (L, u), "south": (u, 0.0), "north": (u, L)}[entry]
                if not blocked(px, py):
                    break
            else:
                raise TargetError(f"could not place target {j} on the {entry} edge outside the obstacles",
                                  name="entry", value=entry)
            heading = normal + float(rng.uniform(-heading_spread_rad, heading_spread_rad))
            out.append(MarkovTarget.create(j, params, px, py, heading, rng, t0_s=t0_s))
        return out
    states = list(entry)
    if len(states) != n:
        raise TargetError(f"got {len(states)} explicit target states for n={n}", name="states", value=len(states))
    for j, (px, py, heading) in enumerate(states):
        if blocked(float(px), float(py)):
            raise TargetError(f"target {j} start ({px}, {py}) is inside an obstacle", name="states", value=(px, py))
        out.append(MarkovTarget.create(j, params, px, py, heading, rng, t0_s=t0_s))
    return out
