"""The ground-truth world: targets, sensor platforms, captures and game over.

Implements the paper's Sec. II game:

* targets follow the Markov motion of eqs. (2)-(3) (:mod:`sim.targets`);
* UGVs follow the unicycle of eq. (1), integrated exactly for a constant
  ``(v, omega)`` over a step; inputs are clipped to the platform bounds; a move
  whose swept footprint (convex hull of the platform polygon at the old and the
  new pose) would touch an obstacle, or whose new footprint would leave the AOI,
  is refused (the UGV stays put and the step is counted as *blocked*);
* UAVs are point-mass copters (:class:`sim.copter.PointMassCopter`) flying to a
  goal over the obstacles, clamped to the AOI, or are posed externally
  (`World.set_uav_pose`) when an autopilot flies them;
* capture: target ``j`` is captured when ``e_j`` -- its distance to the closest
  UGV -- stays ``< epsilon`` for the capture timeframe ``Delta_c``, checked at the
  end of every step (the timer starts at the first step end with ``e_j < eps``
  and resets at the first one with ``e_j >= eps``); the capturer is the closest
  UGV at that instant (ties: lower sensor id);
* escape: a target outside ``[0, L]^2`` at the end of a step is inactive (escaped);
  escapes are evaluated before captures;
* arrivals: a target with an arrival time after ``t0`` is *pending* (not moved, not
  sensed, not capturable) until the first step end at or after its arrival time, when it
  becomes active at its entry state (its own clock starts then);
* game over: every target captured or escaped (none pending), or ``t >= t_max``.

Each target draws its maneuvers from its own generator (``target_rngs``), so a target's
path never depends on which other targets are still active (paired seeds).

UGV-UGV and UGV-UAV contacts are not enforced here (the agents keep separation).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from sim.copter import CopterLimits, PointMassCopter
from sim.errors import WorldError
from sim.sensing import SensorScan, observe
from sim.targets import MarkovTarget, prepare_obstacles, step_targets

__all__ = [
    "WorldError",
    "UgvSpec",
    "UavSpec",
    "Event",
    "World",
    "integrate_unicycle",
    "TARGET_ACTIVE",
    "TARGET_CAPTURED",
    "TARGET_ESCAPED",
    "TARGET_PENDING",
]

TARGET_ACTIVE = 0
TARGET_CAPTURED = 1
TARGET_ESCAPED = 2
TARGET_PENDING = 3
_TIME_TOL_S = 1e-9


@dataclass(frozen=True, eq=False)
class UgvSpec:
    """A ground sensor platform (captures; must avoid obstacles).

    ``platform_xy`` is the convex platform polygon ``A_i`` in the body frame
    (centroid at the origin, x forward), shape (V, 2). ``externally_driven``: the pose comes
    from a rover's autopilot through `World.set_ugv_pose`; `World.step` does not move it.
    """

    sensor_id: int
    x_m: float
    y_m: float
    theta_rad: float
    platform_xy: np.ndarray
    v_max_mps: float
    omega_max_radps: float
    fov_radius_m: float
    v_min_mps: float = 0.0
    externally_driven: bool = False

    def __post_init__(self) -> None:
        poly = np.asarray(self.platform_xy, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise WorldError(f"UGV {self.sensor_id}: platform_xy must be (V>=3, 2), got {poly.shape}",
                             sensor_id=self.sensor_id)
        object.__setattr__(self, "platform_xy", poly)
        if not (self.v_min_mps <= self.v_max_mps and self.omega_max_radps >= 0.0 and self.fov_radius_m >= 0.0):
            raise WorldError(f"UGV {self.sensor_id}: need v_min <= v_max, omega_max >= 0, fov_radius >= 0",
                             sensor_id=self.sensor_id)


@dataclass(frozen=True)
class UavSpec:
    """An aerial sensor platform (detects only; flies over obstacles).

    ``externally_driven``: the pose comes from an autopilot through
    `World.set_uav_pose`; `World.step` does not move it.
    """

    sensor_id: int
    x_m: float
    y_m: float
    alt_m: float
    v_max_mps: float
    accel_max_mps2: float
    fov_radius_m: float
    climb_rate_mps: float = 2.5
    externally_driven: bool = False


@dataclass(frozen=True)
class Event:
    """A world event: ``kind`` in {'capture', 'escape', 'game_over'}; ids are -1 when not applicable."""

    t_s: float
    kind: str
    target_id: int
    sensor_id: int = -1


def integrate_unicycle(
    x_m: np.ndarray, y_m: np.ndarray, theta_rad: np.ndarray, v_mps: np.ndarray, omega_radps: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution of eq. (1) over ``dt_s`` for constant ``(v, omega)``.

    With ``dth = omega dt`` the chord form
    ``dp = v dt sinc(dth / 2) [cos(th + dth/2), sin(th + dth/2)]`` equals
    ``v/omega [sin(th+dth) - sin th, cos th - cos(th+dth)]`` and stays exact and
    stable as ``omega -> 0`` (straight line).  ``theta`` is returned wrapped to [-pi, pi).
    """
    dth = omega_radps * dt_s
    chord = v_mps * dt_s * np.sinc(dth / (2.0 * np.pi))  # np.sinc(u) = sin(pi u)/(pi u)
    mid = theta_rad + 0.5 * dth
    th = np.mod(theta_rad + dth + np.pi, 2.0 * np.pi) - np.pi
    return x_m + chord * np.cos(mid), y_m + chord * np.sin(mid), th


def _footprints(body_flat: np.ndarray, owner: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> np.ndarray:
    """World-frame vertices (sum V, 2) of platform polygons posed at (x, y, th) per owner row."""
    c = np.cos(th)[owner]
    s = np.sin(th)[owner]
    bx, by = body_flat[:, 0], body_flat[:, 1]
    return np.stack([x[owner] + c * bx - s * by, y[owner] + s * bx + c * by], axis=1)


class World:
    """Ground truth of one game.

    Parameters
    ----------
    aoi_size_m : float
        Side ``L`` of the AOI ``[0, L]^2``.
    obstacles : sequence of (V, 2) arrays
        Convex obstacles (CCW vertices).
    targets : sequence of MarkovTarget
        Target ids must be unique; events carry ``target_id``.
    ugvs, uavs : sequences of UgvSpec / UavSpec
        Sensor ids must be unique over both; stored sorted by id.
    epsilon_m : float
        Capture threshold ``epsilon``.
    capture_timeframe_s : float
        Capture timeframe ``Delta_c``.
    t_max_s : float
        Game over at ``t >= t_max_s``.
    rng : numpy.random.Generator
        Spawned into two streams: target motion (only used to spawn the per-target
        streams when ``target_rngs`` is not given) and sensing.
    target_rngs : sequence of numpy.random.Generator, optional
        One generator per target, in the order of ``targets``: each target's maneuvers.
        Default: children spawned from the motion stream, one per target.
    arrival_t_s : sequence of float, optional
        Arrival time per target, in the order of ``targets`` (default: all at ``t0_s``).
        A target arriving later must have been created with ``t0_s`` equal to its arrival.
    p_d, noise_std_m, clutter_rate : float
        Sensing model used by `observe`.
    cmd_timeout_s : float
        A UGV without a new command holds its last one this long, then stops.
    t0_s : float
        Initial time.
    end_when_resolved : bool
        Game over when no target is active or pending (default). False: only at ``t_max_s``
        (a world that moves the vehicles alone, with no targets: :mod:`sim.clock`).

    Notes
    -----
    A UGV spec whose pose is in collision is moved to the nearest free pose as
    by `teleport_ugv`.
    """

    def __init__(
        self,
        aoi_size_m: float,
        obstacles: Sequence[np.ndarray],
        targets: Sequence[MarkovTarget],
        ugvs: Sequence[UgvSpec],
        uavs: Sequence[UavSpec],
        epsilon_m: float,
        capture_timeframe_s: float,
        t_max_s: float,
        *,
        rng: np.random.Generator,
        p_d: float = 1.0,
        noise_std_m: float = 0.0,
        clutter_rate: float = 0.0,
        cmd_timeout_s: float = 1.0,
        t0_s: float = 0.0,
        target_rngs: Sequence[np.random.Generator] | None = None,
        arrival_t_s: Sequence[float] | None = None,
        end_when_resolved: bool = True,
    ) -> None:
        if not aoi_size_m > 0.0:
            raise WorldError(f"aoi_size_m must be > 0, got {aoi_size_m}")
        if not (epsilon_m > 0.0 and capture_timeframe_s >= 0.0 and t_max_s > t0_s):
            raise WorldError("need epsilon_m > 0, capture_timeframe_s >= 0, t_max_s > t0_s")
        self.aoi_size_m = float(aoi_size_m)
        self.obstacles = [np.asarray(o, dtype=float) for o in obstacles]
        self.obstacles_geom: BaseGeometry | None = prepare_obstacles(self.obstacles)
        self._obstacle_bounds = (
            np.array([[*o.min(axis=0), *o.max(axis=0)] for o in self.obstacles]) if self.obstacles else np.empty((0, 4))
        )
        self.epsilon_m = float(epsilon_m)
        self.capture_timeframe_s = float(capture_timeframe_s)
        self.t_max_s = float(t_max_s)
        self.t_s = float(t0_s)
        self.p_d, self.noise_std_m, self.clutter_rate = float(p_d), float(noise_std_m), float(clutter_rate)
        self.cmd_timeout_s = float(cmd_timeout_s)
        self._motion_rng, self._sensing_rng = rng.spawn(2)

        # --- targets
        m = len(targets)
        rngs = list(self._motion_rng.spawn(m)) if target_rngs is None else list(target_rngs)
        arrivals = [float(t0_s)] * m if arrival_t_s is None else [float(a) for a in arrival_t_s]
        if len(rngs) != m or len(arrivals) != m:
            raise WorldError(f"need one generator and one arrival time per target ({m}), "
                             f"got {len(rngs)} and {len(arrivals)}")
        order = sorted(range(m), key=lambda j: targets[j].target_id)
        self.targets = [targets[j] for j in order]
        self._target_rngs = [rngs[j] for j in order]
        self.target_arrival_t_s = np.array([arrivals[j] for j in order], dtype=float)
        ids = [t.target_id for t in self.targets]
        if len(set(ids)) != len(ids):
            raise WorldError(f"duplicate target ids {ids}")
        self.target_ids = np.array(ids, dtype=int)
        pending = self.target_arrival_t_s > self.t_s + _TIME_TOL_S
        self.target_status = np.where(pending, TARGET_PENDING, TARGET_ACTIVE).astype(np.int8)
        self.captured_by = np.full(m, -1, dtype=int)
        self._capture_since_s = np.full(m, np.nan)

        # --- sensors
        all_ids = [s.sensor_id for s in ugvs] + [s.sensor_id for s in uavs]
        if len(set(all_ids)) != len(all_ids):
            raise WorldError(f"duplicate sensor ids {all_ids}")
        ug = sorted(ugvs, key=lambda s: s.sensor_id)
        ua = sorted(uavs, key=lambda s: s.sensor_id)
        self.ugv_specs: tuple[UgvSpec, ...] = tuple(ug)
        self.uav_specs: tuple[UavSpec, ...] = tuple(ua)
        self.ugv_ids = np.array([s.sensor_id for s in ug], dtype=int)
        self.uav_ids = np.array([s.sensor_id for s in ua], dtype=int)
        self._ugv_row = {int(s): i for i, s in enumerate(self.ugv_ids)}
        self._uav_row = {int(s): i for i, s in enumerate(self.uav_ids)}
        nu = len(ug)
        self.ugv_pose = np.array([[s.x_m, s.y_m, s.theta_rad] for s in ug], dtype=float).reshape(nu, 3)
        self._v_lim = np.array([[s.v_min_mps, s.v_max_mps] for s in ug], dtype=float).reshape(nu, 2)
        self._w_max = np.array([s.omega_max_radps for s in ug], dtype=float)
        self._body_flat = (
            np.concatenate([s.platform_xy for s in ug]) if nu else np.empty((0, 2))
        )
        self._body_count = np.array([s.platform_xy.shape[0] for s in ug], dtype=int)
        self._body_start = np.cumsum(self._body_count) - self._body_count
        self._body_owner = np.repeat(np.arange(nu), self._body_count)
        self._circumradius_m = np.array([float(np.max(np.hypot(*s.platform_xy.T))) for s in ug])
        self._cmd = np.zeros((nu, 2))
        self._cmd_t_s = np.full(nu, -np.inf)
        self.ugv_distance_m = np.zeros(nu)
        self.ugv_speed_mps = np.zeros(nu)  # inputs applied in the last step (0 if blocked or stopped)
        self.ugv_omega_radps = np.zeros(nu)
        self.ugv_blocked_steps = np.zeros(nu, dtype=int)

        self._copters = [
            PointMassCopter(
                limits=CopterLimits(v_max_mps=s.v_max_mps, climb_rate_mps=s.climb_rate_mps,
                                    accel_max_mps2=s.accel_max_mps2),
                pos=np.array([s.x_m, s.y_m, s.alt_m], dtype=float),
            )
            for s in ua
        ]
        self._uav_goal = np.array([[s.x_m, s.y_m, s.alt_m] for s in ua], dtype=float).reshape(len(ua), 3)
        self._uav_external = np.array([s.externally_driven for s in ua], dtype=bool)
        self._ugv_external = np.array([s.externally_driven for s in ug], dtype=bool)
        self._ext_speed = np.zeros(len(ug))
        self.uav_distance_m = np.zeros(len(ua))

        self.game_over = False
        self.game_over_reason: str | None = None
        self.end_when_resolved = bool(end_when_resolved)
        self.events: list[Event] = []

        for i, s in enumerate(ug):
            pose = self.ugv_pose[i : i + 1]
            if not self._poses_free(pose[:, 0], pose[:, 1], pose[:, 2], np.array([i]))[0]:
                self.teleport_ugv(s.sensor_id, s.x_m, s.y_m, s.theta_rad)

    # ------------------------------------------------------------------ queries
    @property
    def target_xy(self) -> np.ndarray:
        """(M, 2) true target positions (inactive targets keep their last position)."""
        return np.array([(t.x_m, t.y_m) for t in self.targets], dtype=float).reshape(-1, 2)

    @property
    def target_heading_rad(self) -> np.ndarray:
        return np.array([t.heading_rad for t in self.targets], dtype=float)

    @property
    def target_speed_mps(self) -> np.ndarray:
        return np.array([0.0 if t.waiting else t.speed_mps for t in self.targets], dtype=float)

    @property
    def target_active(self) -> np.ndarray:
        out: np.ndarray = self.target_status == TARGET_ACTIVE
        return out

    @property
    def uav_state(self) -> np.ndarray:
        """(Na, 5) rows ``x_m, y_m, alt_m, vx_mps, vy_mps``."""
        return np.array([[*c.pos, c.vel[0], c.vel[1]] for c in self._copters], dtype=float).reshape(-1, 5)

    def ugv_row(self, sensor_id: int) -> int:
        """Row of a UGV in the ``ugv_*`` arrays."""
        return self._row(self._ugv_row, sensor_id, "UGV")

    def uav_row(self, sensor_id: int) -> int:
        """Row of a UAV in ``uav_state`` / ``uav_distance_m``."""
        return self._row(self._uav_row, sensor_id, "UAV")

    def sensor_distance_m(self) -> dict[int, float]:
        """Distance travelled per sensor id (UGVs: arc length; UAVs: horizontal path length)."""
        d = {int(s): float(v) for s, v in zip(self.ugv_ids, self.ugv_distance_m, strict=True)}
        d.update({int(s): float(v) for s, v in zip(self.uav_ids, self.uav_distance_m, strict=True)})
        return dict(sorted(d.items()))

    def sensor_blocked_steps(self) -> dict[int, int]:
        """Refused (blocked) UGV steps per sensor id; 0 for UAVs."""
        d = {int(s): int(v) for s, v in zip(self.ugv_ids, self.ugv_blocked_steps, strict=True)}
        d.update({int(s): 0 for s in self.uav_ids})
        return dict(sorted(d.items()))

    def ugv_footprint(self, sensor_id: int) -> np.ndarray:
        """(V, 2) world-frame platform polygon of a UGV at its current pose."""
        i = self._row(self._ugv_row, sensor_id, "UGV")
        sel = self._body_owner == i
        return _footprints(self._body_flat[sel], np.zeros(int(sel.sum()), dtype=int), *self.ugv_pose[i : i + 1].T)

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Copies of the whole dynamic state (for records and determinism checks)."""
        return {
            "t_s": np.array([self.t_s]),
            "target_xy": self.target_xy,
            "target_heading_rad": self.target_heading_rad,
            "target_speed_mps": self.target_speed_mps,
            "target_status": self.target_status.copy(),
            "captured_by": self.captured_by.copy(),
            "ugv_pose": self.ugv_pose.copy(),
            "ugv_speed_mps": self.ugv_speed_mps.copy(),
            "uav_state": self.uav_state,
            "ugv_distance_m": self.ugv_distance_m.copy(),
            "ugv_blocked_steps": self.ugv_blocked_steps.copy(),
            "uav_distance_m": self.uav_distance_m.copy(),
        }

    # ------------------------------------------------------------------ geometry
    @staticmethod
    def _row(table: Mapping[int, int], sensor_id: int, what: str) -> int:
        try:
            return table[int(sensor_id)]
        except KeyError:
            raise WorldError(f"no {what} with sensor id {sensor_id} (ids: {sorted(table)})",
                             sensor_id=sensor_id) from None

    def _vertices(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame vertices of UGV ``rows`` (repeats allowed) and their pose index."""
        counts = self._body_count[rows]
        owner = np.repeat(np.arange(rows.size), counts)
        first = np.cumsum(counts) - counts
        vert_idx = np.repeat(self._body_start[rows], counts) + (np.arange(owner.size) - np.repeat(first, counts))
        return self._body_flat[vert_idx], owner

    def _inside_aoi(self, v: np.ndarray, owner: np.ndarray, n: int) -> np.ndarray:
        # a convex footprint is inside the square iff all its vertices are
        bad_v = ~np.all((v >= 0.0) & (v <= self.aoi_size_m), axis=1)
        out: np.ndarray = np.bincount(owner, weights=bad_v, minlength=n) == 0
        return out

    def _poses_free(self, x: np.ndarray, y: np.ndarray, th: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Footprint of UGV ``rows[k]`` at pose ``k`` is inside the AOI and off the obstacles."""
        body, owner = self._vertices(rows)
        v = _footprints(body, owner, x, y, th)
        ok = self._inside_aoi(v, owner, rows.size)
        if self.obstacles_geom is None or rows.size == 0:
            return ok
        polys = shapely.polygons(shapely.linearrings(v, indices=owner))
        free: np.ndarray = ok & ~shapely.intersects(self.obstacles_geom, polys)
        return free

    # ------------------------------------------------------------------ commands
    def teleport_ugv(
        self, sensor_id: int, x_m: float, y_m: float, theta_rad: float, *, search_radius_m: float | None = None
    ) -> tuple[float, float, float]:
        """Place a UGV at ``(x, y, theta)`` (initial deployment X0*).

        If that pose is in collision or outside the AOI, the UGV goes to the
        nearest free point of a square search grid around the request (spacing
        ``max(circumradius / 4, 2 R / 100)``, radius ``R = search_radius_m``,
        default ``L / 4``; ties broken by grid order), keeping ``theta``.

        Returns
        -------
        (x_m, y_m, theta_rad) actually used.

        Raises
        ------
        WorldError
            No free point within the search radius.
        """
        i = self._row(self._ugv_row, sensor_id, "UGV")
        th = float(theta_rad)
        row = np.array([i])
        if self._poses_free(np.array([x_m], float), np.array([y_m], float), np.array([th]), row)[0]:
            self.ugv_pose[i] = (x_m, y_m, th)
            return float(x_m), float(y_m), th
        R = self.aoi_size_m / 4.0 if search_radius_m is None else float(search_radius_m)
        step = max(self._circumradius_m[i] / 4.0, 2.0 * R / 100.0)
        k = int(math.ceil(R / step))
        g = np.arange(-k, k + 1) * step
        gx, gy = np.meshgrid(g, g)
        off = np.stack([gx.ravel(), gy.ravel()], axis=1)
        d = np.hypot(off[:, 0], off[:, 1])
        keep = d <= R + 1e-12
        off, d = off[keep], d[keep]
        order = np.argsort(d, kind="stable")
        cand = np.array([x_m, y_m], float) + off[order]
        for lo in range(0, cand.shape[0], 4096):
            c = cand[lo : lo + 4096]
            n = c.shape[0]
            free = self._poses_free(c[:, 0], c[:, 1], np.full(n, th), np.full(n, i))
            hit = np.flatnonzero(free)
            if hit.size:
                px, py = c[hit[0]]
                self.ugv_pose[i] = (px, py, th)
                return float(px), float(py), th
        raise WorldError(f"UGV {sensor_id}: no collision-free pose within {R} m of ({x_m}, {y_m})", sensor_id=sensor_id)

    def teleport_uav(self, sensor_id: int, x_m: float, y_m: float, alt_m: float | None = None) -> None:
        """Place a UAV at rest at ``(x, y)`` (clamped to the AOI) for the initial deployment; it hovers there.

        Unlike `set_uav_pose` this adds nothing to the distance travelled.
        """
        i = self._row(self._uav_row, sensor_id, "UAV")
        c = self._copters[i]
        x = min(max(float(x_m), 0.0), self.aoi_size_m)
        y = min(max(float(y_m), 0.0), self.aoi_size_m)
        z = float(c.pos[2]) if alt_m is None else float(alt_m)
        c.pos = np.array([x, y, z])
        c.vel = np.zeros(3)
        self._uav_goal[i] = (x, y, z)

    def set_ugv_pose(self, sensor_id: int, x_m: float, y_m: float, theta_rad: float,
                     speed_mps: float = 0.0) -> None:
        """Set a UGV pose from its rover's autopilot (an externally driven UGV; adds the displacement to its
        distance). Captures are judged on this pose."""
        i = self._row(self._ugv_row, sensor_id, "UGV")
        x0, y0, _ = self.ugv_pose[i]
        self.ugv_distance_m[i] += math.hypot(x_m - x0, y_m - y0)
        self.ugv_pose[i] = (x_m, y_m, theta_rad)
        self._ext_speed[i] = speed_mps

    def set_uav_pose(
        self, sensor_id: int, x_m: float, y_m: float, alt_m: float, vx_mps: float | None = None,
        vy_mps: float | None = None,
    ) -> None:
        """Set a UAV pose from an external autopilot (adds the horizontal displacement to its distance)."""
        i = self._row(self._uav_row, sensor_id, "UAV")
        c = self._copters[i]
        self.uav_distance_m[i] += math.hypot(x_m - c.pos[0], y_m - c.pos[1])
        c.pos = np.array([x_m, y_m, alt_m], dtype=float)
        if vx_mps is not None and vy_mps is not None:
            c.vel = np.array([vx_mps, vy_mps, 0.0], dtype=float)

    # ------------------------------------------------------------------ step
    def set_uav_speed(self, sensor_id: int, speed_mps: float | None) -> None:
        """Hold a UAV flown by sim below ``speed_mps`` (None: its top speed) from the next step on."""
        i = self._row(self._uav_row, sensor_id, "UAV")
        if speed_mps is not None and not (math.isfinite(speed_mps) and speed_mps >= 0.0):
            raise WorldError(f"UAV {sensor_id}: speed must be finite and >= 0, got {speed_mps}", sensor_id=sensor_id)
        self._copters[i].speed_cap_mps = math.inf if speed_mps is None else float(speed_mps)

    def step(
        self,
        dt_s: float,
        ugv_cmds: Mapping[int, tuple[float, float]] | None = None,
        uav_goals: Mapping[int, tuple[float, float]] | None = None,
    ) -> list[Event]:
        """Advance the world by ``dt_s``.

        Parameters
        ----------
        dt_s : float
        ugv_cmds : mapping sensor id -> (v_mps, omega_radps)
            New UGV inputs (clipped to ``[v_min, v_max] x [-omega_max, omega_max]``).
            A UGV without an entry keeps its last input for ``cmd_timeout_s``, then stops.
        uav_goals : mapping sensor id -> (x_m, y_m)
            New UAV position goals (clamped to the AOI); kept until replaced.

        Returns
        -------
        list of Event
            Escapes (by target id), then captures (by target id), then game over.

        Raises
        ------
        WorldError
            After game over, for a non-positive ``dt_s``, an unknown sensor id or a
            non-finite command.
        """
        if self.game_over:
            raise WorldError("the game is over")
        if not dt_s > 0.0:
            raise WorldError(f"dt_s must be > 0, got {dt_s}")
        L = self.aoi_size_m
        t_new = self.t_s + dt_s

        # --- inputs
        for sid, (v_cmd, w_cmd) in (ugv_cmds or {}).items():
            i = self._row(self._ugv_row, sid, "UGV")
            if not (math.isfinite(v_cmd) and math.isfinite(w_cmd)):
                raise WorldError(f"UGV {sid}: non-finite command ({v_cmd}, {w_cmd})", sensor_id=sid)
            self._cmd[i] = (v_cmd, w_cmd)
            self._cmd_t_s[i] = self.t_s
        for sid, (gx, gy) in (uav_goals or {}).items():
            i = self._row(self._uav_row, sid, "UAV")
            if not (math.isfinite(gx) and math.isfinite(gy)):
                raise WorldError(f"UAV {sid}: non-finite goal ({gx}, {gy})", sensor_id=sid)
            self._uav_goal[i, 0] = min(max(gx, 0.0), L)
            self._uav_goal[i, 1] = min(max(gy, 0.0), L)

        # --- targets (eq. 3)
        active = np.flatnonzero(self.target_status == TARGET_ACTIVE)
        step_targets([self.targets[j] for j in active], dt_s, [self._target_rngs[j] for j in active],
                     self.obstacles_geom)

        # --- UGVs (eq. 1)
        if self.ugv_ids.size:
            fresh = ((self.t_s - self._cmd_t_s) < self.cmd_timeout_s - _TIME_TOL_S) & ~self._ugv_external
            v = np.where(fresh, np.clip(self._cmd[:, 0], self._v_lim[:, 0], self._v_lim[:, 1]), 0.0)
            w = np.where(fresh, np.clip(self._cmd[:, 1], -self._w_max, self._w_max), 0.0)
            moving = np.flatnonzero((v != 0.0) | (w != 0.0))
            self.ugv_speed_mps[:] = np.where(self._ugv_external, self._ext_speed, v)
            self.ugv_omega_radps[:] = w
            if moving.size:
                x0, y0, th0 = self.ugv_pose[moving].T
                x1, y1, th1 = integrate_unicycle(x0, y0, th0, v[moving], w[moving], dt_s)
                ok = self._moves_free(moving, x0, y0, th0, x1, y1, th1)
                good = moving[ok]
                self.ugv_pose[good, 0] = x1[ok]
                self.ugv_pose[good, 1] = y1[ok]
                self.ugv_pose[good, 2] = th1[ok]
                self.ugv_distance_m[good] += np.abs(v[good]) * dt_s
                self.ugv_blocked_steps[moving[~ok]] += 1
                self.ugv_speed_mps[moving[~ok]] = 0.0
                self.ugv_omega_radps[moving[~ok]] = 0.0

        # --- UAVs (point mass, over obstacles, clamped to the AOI)
        for i, c in enumerate(self._copters):
            if self._uav_external[i]:
                continue
            px, py = float(c.pos[0]), float(c.pos[1])
            c.step(dt_s, self._uav_goal[i])
            for k in (0, 1):
                if not 0.0 <= c.pos[k] <= L:
                    c.pos[k] = min(max(float(c.pos[k]), 0.0), L)
                    c.vel[k] = 0.0
            self.uav_distance_m[i] += math.hypot(float(c.pos[0]) - px, float(c.pos[1]) - py)

        self.t_s = t_new
        events: list[Event] = []

        # --- escapes: outside [0, L]^2
        if active.size:
            txy = self.target_xy[active]
            out = np.any((txy < 0.0) | (txy > L), axis=1)
            for j in active[out]:
                self.target_status[j] = TARGET_ESCAPED
                self._capture_since_s[j] = np.nan
                events.append(Event(self.t_s, "escape", int(self.target_ids[j]), -1))
            active, txy = active[~out], txy[~out]

        # --- captures: e_j < eps for Delta_c, capturer = closest UGV
        if active.size and self.ugv_ids.size:
            d = np.hypot(txy[:, None, 0] - self.ugv_pose[None, :, 0], txy[:, None, 1] - self.ugv_pose[None, :, 1])
            closest = np.argmin(d, axis=1)  # first minimum -> lower sensor id on ties
            e = d[np.arange(active.size), closest]
            near = e < self.epsilon_m
            since = self._capture_since_s[active]
            since = np.where(near & np.isnan(since), self.t_s, since)
            since = np.where(near, since, np.nan)
            self._capture_since_s[active] = since
            done = near & (self.t_s - since >= self.capture_timeframe_s - _TIME_TOL_S)
            for q in np.flatnonzero(done):
                j = active[q]
                sid = int(self.ugv_ids[closest[q]])
                self.target_status[j] = TARGET_CAPTURED
                self.captured_by[j] = sid
                self._capture_since_s[j] = np.nan
                events.append(Event(self.t_s, "capture", int(self.target_ids[j]), sid))

        # --- arrivals: pending targets whose time has come enter at their entry state
        arriving = (self.target_status == TARGET_PENDING) & (self.target_arrival_t_s <= self.t_s + _TIME_TOL_S)
        self.target_status[arriving] = TARGET_ACTIVE

        # --- game over
        if self.end_when_resolved and not np.any((self.target_status == TARGET_ACTIVE)
                                                 | (self.target_status == TARGET_PENDING)):
            self.game_over, self.game_over_reason = True, "all_targets_resolved"
        elif self.t_s >= self.t_max_s - _TIME_TOL_S:
            self.game_over, self.game_over_reason = True, "t_max"
        if self.game_over:
            events.append(Event(self.t_s, "game_over", -1, -1))
        self.events.extend(events)
        return events

    def _moves_free(
        self, rows: np.ndarray, x0: np.ndarray, y0: np.ndarray, th0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
        th1: np.ndarray,
    ) -> np.ndarray:
        """New footprint inside the AOI and swept hull (old + new footprint) off the obstacles."""
        body, owner = self._vertices(rows)
        v1 = _footprints(body, owner, x1, y1, th1)
        ok = self._inside_aoi(v1, owner, rows.size)
        if self.obstacles_geom is None:
            return ok
        # broad phase: the hull lies in the disk (midpoint, circumradius + |dp| / 2);
        # only disks that reach an obstacle's bounding box go to shapely
        mx, my = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        rad = self._circumradius_m[rows] + 0.5 * np.hypot(x1 - x0, y1 - y0)
        bb = self._obstacle_bounds
        gx = np.maximum(np.maximum(bb[None, :, 0] - mx[:, None], mx[:, None] - bb[None, :, 2]), 0.0)
        gy = np.maximum(np.maximum(bb[None, :, 1] - my[:, None], my[:, None] - bb[None, :, 3]), 0.0)
        near = np.flatnonzero(np.any(gx * gx + gy * gy <= (rad * rad)[:, None] * (1.0 + 1e-9), axis=1) & ok)
        if near.size == 0:
            return ok
        sel = np.isin(owner, near)
        sub_owner = np.searchsorted(near, owner[sel])
        v0 = _footprints(body[sel], sub_owner, x0[near], y0[near], th0[near])
        pts = shapely.multipoints(np.stack([v0, v1[sel]], axis=1).reshape(-1, 2), indices=np.repeat(sub_owner, 2))
        ok[near] = ~shapely.intersects(self.obstacles_geom, shapely.convex_hull(pts))
        return ok

    # ------------------------------------------------------------------ sensing
    def observe(self, rng: np.random.Generator | None = None) -> list[SensorScan]:
        """One raw scan per sensor (UGVs and UAVs, by increasing sensor id), from the current truth.

        ``SensorScan.sensor_index`` holds the sensor id.  Uses the world's
        sensing stream unless ``rng`` is given.
        """
        ids = np.concatenate([self.ugv_ids, self.uav_ids])
        xy = np.concatenate([self.ugv_pose[:, :2], self.uav_state[:, :2]])
        r = np.array([s.fov_radius_m for s in self.ugv_specs] + [s.fov_radius_m for s in self.uav_specs], dtype=float)
        order = np.argsort(ids, kind="stable")
        return observe(
            xy[order],
            r[order],
            self.target_xy,
            self.target_active,
            self.p_d,
            self.noise_std_m,
            self.clutter_rate,
            self.aoi_size_m,
            self._sensing_rng if rng is None else rng,
            sensor_ids=ids[order],
        )
