"""The sensor agent: one sensor's logic, pure (docs/architecture.md "agents.sensor --id i").

Each tick the agent

1. turns its raw observation into a :class:`Detection` for fusion (with its own pose,
   FOV and noise, and with returns outside its own FOV disk removed);
2. follows the coordinator's :class:`Assignment`: *deploy* (go to X0*), *detect* or
   *pursue*;
3. plans on its own connectivity graph G_i (its platform, its FOV radius, its obstacle
   rules): in detection mode the channel of eq. (23) to kappa_f, with Delta P_S (eq. 20)
   for the unobserved tracks and P_R (eq. 21) from the C-targets of the partially
   observed tracks; in pursuit mode the interception point (Newton's method) and the
   shortest obstacle-free channel to it;
4. tracks the channel: a UGV with the potential-field inner loop on the unicycle (eq. 1)
   -> :class:`Cmd` to sim; a UAV sends its waypoints as a :class:`Plan` (to sim, or to
   its MAVLink bridge).

Strategies for comparisons (``sim batch --strategy``): ``paper`` (the above),
``paper-memory`` (the above with the search memory as f_p), ``memory-greedy`` (the
memory's expected first detections with sequential greedy coordination, ``agents.greedy``),
``static`` (hold X0*, move only to pursue), ``lawnmower`` (boustrophedon sweep of an own
strip), ``random`` (random free waypoints), and the ablations of ``paper-memory``
(``protocol.strategies``: what each removes is read here from its :class:`Parts`). All
pursue the same way.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from agents import coverage, greedy, planner
from agents.control import ControlParams, follow_channel, obstacle_set
from agents.decomposition import c_target, observation_labels
from agents.detectors import DROP_REASONS, Detector, SensorState, screen
from agents.inputs import decomposition_for, free_points_for, track_prior
from agents.intercept import NoIntercept, intercept_on_graph, intercept_time
from agents.planner import PlanningError
from agents.search_memory import SearchMemory
from protocol import keys, rng
from protocol.frames import GeoFrame
from protocol.lockstep import Outgoing
from protocol.messages import (
    Assignment,
    Cmd,
    DeclaredEvent,
    Detection,
    Envelope,
    LinkStatus,
    Observation,
    Plan,
    Pose,
    SensorReport,
    Sighting,
    Tick,
    Tracks,
    TrackState,
)
from protocol.scenario import Scenario, ScenarioError
from protocol.strategies import DEFAULT_STRATEGY, STRATEGIES, base_of, check_strategy, parts_of

POSE_STALE_S = 5.0         # a peer pose older than this is not counted in X (eq. 20)
PURSUIT_REPLAN_S = 1.0     # pursuit channel refresh period
DIRECT_APPROACH_M = 6.0    # closer than this (and in line of sight) go straight at the target
LEAD_S = 1.0               # aim this far ahead of the target on the final approach
MIN_REPLAN_S = 1.0         # at most one extra replan per second when tracks change
PLAN_N_THETA = 32          # headings of the P_S quadrature while planning (ranking, not reporting)

_FAR_SLACK_M = 1e-3        # slack of the distance bounds that skip far C-targets (m), far above rounding

PLANNING = tuple(s for s in STRATEGIES if parts_of(s).planner in ("eq23", "greedy"))  # plan by eq. (23)'s channel
PlanKey = tuple[object, ...]  # what a plan was made for: ("detect", goal), ("pursue", track_id), ...


@dataclass
class _Peer:
    x_m: float
    y_m: float
    t_s: float
    is_ugv: bool


class AgentNode:
    """One sensor's logic (no I/O): ``on_tick(tick, inbox) -> messages``.

    Checkpoints (protocol.checkpoint) hold every attribute but ``CHECKPOINT_DERIVED`` (what
    the constructor rebuilds from the scenario): new planning state set on ``self`` is
    checkpointed with no other change; an object that is neither plain data, numpy, nor a
    project dataclass/class needs ``checkpoint_state()``/``restore_checkpoint_state()``.
    """

    CHECKPOINT_DERIVED = ("scenario", "spec", "decomp", "prior", "params", "obstacles", "parts", "_disks",
                          "detector", "geo")

    def __init__(self, scenario: Scenario, sensor_id: int, seed: int = 0, strategy: str = DEFAULT_STRATEGY,
                 world: str = "sim", detector: Detector | None = None, mavlink: bool = False) -> None:
        """``world``: the game's (keys.WORLDS); with ``external`` a UGV declares its captures.
        ``detector``: this sensor's own detector, run every tick (agents.detectors).
        ``mavlink``: an autopilot moves this sensor, so it drives to X0* (eq. 22) along a channel
        instead of being placed there by sim."""
        check_strategy(strategy)   # ValueError naming the strategies (NAME or NAME@F)
        if world not in keys.WORLDS:
            raise ValueError(f"world: expected one of {keys.WORLDS}, got {world!r}")
        self.scenario = scenario
        self.spec = scenario.sensor(sensor_id)
        self.id = sensor_id
        self.name = f"sensor/{sensor_id}"
        self.strategy = strategy
        self.base = base_of(strategy)   # the strategy without its detection speed (NAME@F)
        self.parts = parts_of(strategy)
        self.decomp = decomposition_for(scenario, sensor_id)
        self.prior = track_prior(scenario)
        self.rng = rng.agent_stream(scenario.game.seed, seed, sensor_id)
        self.params = ControlParams(
            v_max_mps=self.spec.v_max_mps, omega_max_radps=self.spec.omega_max_radps,
            separation_m=scenario.planner.separation_m, body_radius_m=self.spec.radius_m,
            accept_radius_m=max(1.0, 0.25 * scenario.aoi.cell_m),
        )
        # shapely polygons, boundaries and boxes built once, not on every control step
        self.obstacles = obstacle_set(scenario.obstacle_arrays() if self.spec.is_ugv else [])
        self.pose: Pose | None = None
        self.peers: dict[int, _Peer] = {}
        self.tracks: tuple[TrackState, ...] = ()
        self.tracks_t_s = -math.inf
        self.assignment: Assignment | None = None
        self.mode = "detect"
        self.waypoints = np.empty((0, 2))
        self.wp_index = 0
        self.last_plan_t = -math.inf
        self.plan_key: PlanKey = ()
        self.link_down: set[int] = set()
        self.stats = {"replans": 0, "planning_failures": 0, "detections": 0}
        self._sweep: np.ndarray | None = None
        self._sweep_i = 0
        self._plan_dirty = False
        self._last_relevant: tuple[int, ...] = ()
        # memory-greedy: the latest detection-mode goal [x, y, r] of each lower-id sensor (its Plan)
        self.peer_goals: dict[int, tuple[float, float, float]] = {}
        self._disks: greedy.DiskMatrix | None = None
        # paper-memory and its kin: f_p is the undetected-target intensity, advanced every tick
        self.memory = SearchMemory(scenario) if self.parts.memory else None
        # the world outside (docs/external-world.md): the own detector's scans, screened; declared captures
        self.world = world
        self.detector = detector
        self.mavlink = mavlink
        # a sensor on MAVLink drives to its X0* position: (x, y, deadline) until it is there or gives up
        self.x0_goal: tuple[float, float, float] | None = None
        self.geo = GeoFrame.from_origin(scenario.aoi.origin)
        self.stats.update({f"dropped_{r}": 0 for r in DROP_REASONS})
        # scans (sim's observations or the detector's reports) that came before the own pose: nothing to
        # place them by, so they are dropped, but counted
        self.stats.update({"reports": 0, "captures_declared": 0, "dropped_before_pose": 0})
        self.scan_seq = 0
        self.last_scan: tuple[float, tuple[tuple[float, float], ...]] | None = None   # (t_s, points) of the own
        self.near_since: tuple[int, float] | None = None   # (track id, since when) within the capture radius
        self.declared: set[int] = set()                    # track ids this UGV declared captured

    def subscriptions(self) -> Sequence[str]:
        i = self.id
        subs: tuple[str, ...] = (keys.sensor(i, "observation"), keys.sensor(i, "assignment"), "sensor/*/pose",
                                 "sensor/*/status", keys.TRACKS)
        if self.parts.planner == "greedy":
            subs += ("sensor/*/plan",)  # sequential greedy: the goals of the sensors before this one
        return subs

    # ------------------------------------------------------------------ tick
    def on_tick(self, tick: Tick, inbox: Sequence[tuple[str, Envelope]]) -> list[Outgoing]:
        out: list[Outgoing] = []
        observations: list[Observation | SensorReport] = []
        tracks_changed = False
        for rel, env in inbox:
            msg = env.msg
            sid = keys.sensor_id_of(rel)
            if isinstance(msg, Pose) and sid is not None and msg.sensor_id == sid:
                if sid == self.id:
                    if self.pose is None or msg.t_s >= self.pose.t_s:
                        self.pose = msg
                else:
                    try:
                        is_ugv = self.scenario.sensor(sid).is_ugv
                    except ScenarioError:
                        continue  # a sensor the scenario does not know: not ours to count
                    self.peers[sid] = _Peer(msg.x_m, msg.y_m, msg.t_s, is_ugv)
            elif (isinstance(msg, Observation) and msg.sensor_id == self.id and self.world == "sim") or (
                    isinstance(msg, SensorReport) and msg.sensor_id == self.id and self.world == "external"):
                observations.append(msg)   # each world's own form only (sim's scan; the own detector's report)
            elif isinstance(msg, Assignment) and msg.sensor_id == self.id:
                self.assignment = msg
            elif isinstance(msg, Tracks) and msg.t_s >= self.tracks_t_s:
                self.tracks, self.tracks_t_s = msg.tracks, msg.t_s
                tracks_changed = True
            elif isinstance(msg, LinkStatus) and sid is not None:
                (self.link_down.add if msg.state == "down" else self.link_down.discard)(sid)
            elif isinstance(msg, Plan) and sid is not None and msg.sensor_id == sid and sid < self.id:
                self._peer_plan(msg)
        for obs in observations:
            det = self._detection(obs) if isinstance(obs, Observation) else self._report_detection(obs, tick)
            if det is not None:
                out.append((keys.sensor(self.id, "detection"), det))
        if self.detector is not None and self.pose is not None:
            det = self._own_detection(tick)
            if det is not None:
                out.append((keys.sensor(self.id, "detection"), det))
        if self.pose is None:
            return out  # not placed yet: nothing to plan from
        if self.memory is not None:
            self.memory.advance(tick.t_s, self._network(tick.t_s))  # this tick's scans by the counted network X
        out += self._decide(tick, tracks_changed)
        return out

    def _peer_plan(self, msg: Plan) -> None:
        """A lower-id sensor's plan: its goal while in detection mode, nothing otherwise (memory-greedy)."""
        try:
            r = self.scenario.sensor(msg.sensor_id).fov_radius_m
        except ScenarioError:
            return
        if msg.mode == "detect" and msg.waypoints:
            x, y = msg.waypoints[-1]
            self.peer_goals[msg.sensor_id] = (float(x), float(y), float(r))
        else:
            self.peer_goals.pop(msg.sensor_id, None)

    def _relevant_partials(self) -> tuple[int, ...]:
        """Partially observed tracks this sensor could reach within the relevance horizon."""
        if self.pose is None or not self.parts.c_targets:
            return ()
        pl = self.scenario.planner
        reach = self.spec.v_max_mps * pl.relevance_horizon_s + self.spec.fov_radius_m
        return tuple(t.track_id for t in self.tracks if t.status == "partial"
                     and math.hypot(t.x_m - self.pose.x_m, t.y_m - self.pose.y_m) <= reach)

    def _detection(self, obs: Observation) -> Detection | None:
        pose = self.pose
        if pose is None:
            self.stats["dropped_before_pose"] += 1
            return None
        r = self.spec.fov_radius_m
        # a return outside the disk cannot be ours (a corrupt or mis-addressed scan)
        gate_m = r + 3 * self.scenario.sensing.noise_std_m
        pts = tuple(p for p in obs.points if math.hypot(p[0] - pose.x_m, p[1] - pose.y_m) <= gate_m)
        self.stats["detections"] += len(pts)
        return Detection(sensor_id=self.id, t_s=obs.t_s, scan=obs.scan, sensor_x_m=pose.x_m, sensor_y_m=pose.y_m,
                         fov_radius_m=r, sigma_m=self.scenario.sensing.noise_std_m, points=pts)

    # ------------------------------------------------------------------ the world outside
    def _state(self, t_s: float) -> SensorState:
        here = self._here()
        return SensorState(sensor_id=self.id, t_s=t_s, x_m=here.x_m, y_m=here.y_m, heading_rad=here.heading_rad,
                           alt_m=here.alt_m, fov_radius_m=self.spec.fov_radius_m)

    def _screened_detection(self, sightings: Sequence[Sighting], t_s: float, scan: int, tick: Tick) -> Detection:
        """A scan of the own detector, converted and screened (agents.detectors), as a Detection for fusion."""
        here = self._here()
        sc = screen(sightings, self._state(t_s), self.geo, report_t_s=t_s, now_s=tick.t_s, dt_s=tick.dt_s,
                    default_sigma_m=self.scenario.sensing.noise_std_m)
        for reason, n in sc.dropped.items():
            self.stats[f"dropped_{reason}"] += n
        self.stats["reports"] += 1
        self.stats["detections"] += len(sc.points)
        if "future" not in sc.dropped:
            self.last_scan = (t_s, sc.points)
        return Detection(sensor_id=self.id, t_s=min(t_s, tick.t_s), scan=scan, sensor_x_m=here.x_m,
                         sensor_y_m=here.y_m, fov_radius_m=self.spec.fov_radius_m, sigma_m=sc.sigma_m,
                         points=sc.points)

    def _report_detection(self, rep: SensorReport, tick: Tick) -> Detection | None:
        """A scan the sensor's detector process published (sensor/<i>/observation)."""
        if self.pose is None:
            self.stats["dropped_before_pose"] += 1
            return None
        if not (rep.t_s <= tick.t_s + tick.dt_s + 1e-9):
            self.stats["dropped_future"] += max(len(rep.sightings), 1)   # never trusted, never passed on
            return None
        return self._screened_detection(rep.sightings, rep.t_s, rep.scan, tick)

    def _own_detection(self, tick: Tick) -> Detection | None:
        """The in-process detector's scan of this tick (``--detector``)."""
        assert self.detector is not None
        self.scan_seq += 1
        return self._screened_detection(list(self.detector.detect(self._state(tick.t_s))), tick.t_s, self.scan_seq,
                                        tick)

    def _declare_capture(self, t: float) -> list[Outgoing]:
        """A UGV in pursuit declares the capture of its track (no world to decide it: docs/external-world.md).

        When its own pose stayed within the capture radius of the track's estimate (predicted
        to ``t``) for the capture timeframe; and when its own detector has scanned in the last
        two ticks, only if that scan holds a sighting inside the radius too (``confirmed``).
        """
        a = self.assignment
        if self.world != "external" or not self.spec.is_ugv or a is None or a.mode != "pursue":
            self.near_since = None
            return []
        tr = next((x for x in self.tracks if x.track_id == a.track_id), None)
        if tr is None or tr.track_id in self.declared:
            self.near_since = None
            return []
        here = self._here()
        dt = max(0.0, t - self.tracks_t_s)
        ex, ey = tr.x_m + tr.vx_mps * dt, tr.y_m + tr.vy_mps * dt
        eps = self.scenario.game.capture_radius_m
        d = math.hypot(ex - here.x_m, ey - here.y_m)
        if d >= eps:
            self.near_since = None
            return []
        if self.near_since is None or self.near_since[0] != tr.track_id:
            self.near_since = (tr.track_id, t)
        if t - self.near_since[1] < self.scenario.game.capture_timeframe_s - 1e-9:
            return []
        scan_t, scan_pts = self.last_scan if self.last_scan is not None else (-math.inf, ())
        recent = t - scan_t <= 2.0 * self.scenario.game.dt_s + 1e-9
        confirmed = recent and any(math.hypot(px - here.x_m, py - here.y_m) < eps for px, py in scan_pts)
        if recent and not confirmed:
            return []   # the detector looks inside the radius and sees nobody: not yet
        self.declared.add(tr.track_id)
        self.near_since = None
        self.stats["captures_declared"] += 1
        return [(keys.sensor(self.id, "capture"),
                 DeclaredEvent(t_s=t, kind="capture", track_id=tr.track_id, sensor_id=self.id, x_m=float(ex),
                               y_m=float(ey), distance_m=float(d), confirmed=bool(confirmed)))]

    # ------------------------------------------------------------------ modes
    def _decide(self, tick: Tick, tracks_changed: bool) -> list[Outgoing]:
        a = self.assignment
        if a is None:
            return []  # not deployed yet (X0* comes with the coordinator's first word)
        mode = a.mode
        t = tick.t_s
        new_mode = mode != self.mode
        self.mode = mode
        if mode == "deploy":
            if new_mode and self.mavlink:
                self._start_x0(a, t)
            elif new_mode:
                self._set_plan(np.array([[a.goal_x_m, a.goal_y_m]]), t, ("deploy",))
        elif mode == "pursue":
            self.x0_goal = None   # pursuit comes first; X0* is moot afterwards
            if new_mode or t - self.last_plan_t >= PURSUIT_REPLAN_S - 1e-9:
                self._plan_pursuit(t)
        elif mode == "detect":
            due = new_mode or t - self.last_plan_t >= self.scenario.planner.replan_period_s - 1e-9
            if not due and tracks_changed and self.base in PLANNING and t - self.last_plan_t >= MIN_REPLAN_S - 1e-9:
                # a new game round (paper III): replan when the reachable partial tracks change
                rel = self._relevant_partials()
                due = rel != self._last_relevant
            if due:
                self._last_relevant = self._relevant_partials()
                self._plan_detection(t)
        out: list[Outgoing] = []
        if self._plan_dirty:
            out.append((keys.sensor(self.id, "plan"),
                        Plan(sensor_id=self.id, t_s=t, mode=mode, alt_m=self.spec.altitude_m,
                             waypoints=tuple((float(x), float(y)) for x, y in self.waypoints),
                             speed_mps=self._detect_speed() if mode == "detect" else None)))
            self._plan_dirty = False
        if self.spec.is_ugv:
            v, w = self._control()
            out.append((keys.sensor(self.id, "cmd"), Cmd(sensor_id=self.id, t_s=t, v_mps=v, omega_radps=w)))
        if self.world == "external":
            out += self._declare_capture(t)
        return out

    def _set_plan(self, waypoints: np.ndarray, t: float, key: PlanKey) -> None:
        wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        self.last_plan_t = t
        self.stats["replans"] += 1
        if key == self.plan_key and len(wps) == len(self.waypoints) and np.allclose(wps, self.waypoints, atol=1e-6):
            return
        self.plan_key = key
        self.waypoints = wps
        self.wp_index = 0
        self._plan_dirty = True

    def _here(self) -> Pose:
        """The own pose: planning and control only run once it is known (``on_tick`` returns before)."""
        assert self.pose is not None, "planning before the first pose"
        return self.pose

    def _xy(self) -> np.ndarray:
        here = self._here()
        return np.array([here.x_m, here.y_m])

    def _network(self, t: float) -> np.ndarray:
        """X: every counted sensor's FOV disk, this one first (rows [x, y, r])."""
        here = self._here()
        rows = [[here.x_m, here.y_m, self.spec.fov_radius_m]]
        for sid in sorted(self.peers):
            p = self.peers[sid]
            if t - p.t_s > POSE_STALE_S or sid in self.link_down:
                continue
            rows.append([p.x_m, p.y_m, self.scenario.sensor(sid).fov_radius_m])
        return np.asarray(rows, dtype=float)

    # ------------------------------------------------------------------ detection mode
    def _start_x0(self, a: Assignment, t: float) -> None:
        """A sensor on MAVLink is not placed at X0* by sim: it drives there, along a channel for a UGV.

        It counts as there within a quarter of its FOV radius (its disk then overlaps the planned
        one by about 70%), or gives up at twice the straight-line time at top speed plus a
        replanning period (an autopilot that stops short, a blocked rover).
        """
        goal = np.array([a.goal_x_m, a.goal_y_m])
        far = float(np.hypot(*(goal - self._xy())))
        self.x0_goal = (float(goal[0]), float(goal[1]),
                        t + 2.0 * far / self.spec.v_max_mps + self.scenario.planner.replan_period_s)
        self._plan_x0(t)

    def _plan_x0(self, t: float) -> bool:
        """Plan (or keep) the channel to X0*; False once there or given up (detection mode plans then)."""
        if self.x0_goal is None:
            return False
        gx, gy, deadline = self.x0_goal
        goal = np.array([gx, gy])
        d = self.decomp
        start, end = d.cell_of(self._xy()), d.cell_of(goal)
        if np.hypot(*(goal - self._xy())) <= 0.25 * self.spec.fov_radius_m or t > deadline or start < 0 or end < 0:
            self.x0_goal = None
            return False
        if self.plan_key[:1] == ("x0",) and len(self.waypoints):
            self.last_plan_t = t
            return True
        try:
            path = planner.shortest_channel(d, start, end)
        except PlanningError:
            self.x0_goal = None
            return False
        self._set_waypoints_from(path, t, ("x0",), end_xy=goal)
        return True

    def _plan_detection(self, t: float) -> None:
        d = self.decomp
        start = d.cell_of(self._xy())
        if start < 0:
            self.stats["planning_failures"] += 1
            return
        if self._plan_x0(t):
            return   # a sensor on MAVLink is still on its way to X0*
        if self.base == "static":
            self._set_plan(self._xy()[None, :] if not len(self.waypoints) else self.waypoints[-1:], t, ("static",))
            return
        if self.base == "lawnmower":
            self._plan_sweep(t, start)
            return
        if self.base == "random":
            if (len(self.waypoints) and self.plan_key[:1] == ("random",)
                    and np.hypot(*(self.waypoints[-1] - self._xy())) > self.params.accept_radius_m):
                self.last_plan_t = t
                return
            reach = np.flatnonzero(d.component == d.component[start])
            goal = int(reach[self.rng.integers(len(reach))])
            self._channel_to(start, goal, t, ("random", goal))
            return
        # paper: eq. (23) with eq. (4) rewards on G_i; paper-memory: the same, with f_p the
        # search memory's undetected-target intensity instead of uniform (agents.search_memory)
        parts = self.parts
        X = self._network(t)
        if not parts.coordinated:
            X = X[:1]  # ablation: Delta P_S as if this sensor were alone (the memory still counts every scan)
        pts, wts = free_points_for(self.scenario)
        if self.memory is not None:
            mem = self.memory.weights()
            wts = wts if mem is None else mem
        kk = 1 if parts.k1 else self.scenario.planner.ps_k
        # ablation no-ctargets: partial tracks do not attract detection mode (P_R = 0, eq. 21 left out)
        p_r = self._p_r(t) if parts.c_targets else np.zeros(d.n_cells)
        pl = self.scenario.planner
        # kappa_f over every reachable cell of G_i, "stay" included (eq. 23); the optional
        # receding horizon (plan_radius_m > 0) keeps the cells within that radius and every
        # observation cell as candidates, the others are only crossed
        if pl.plan_radius_m > 0:
            near = np.hypot(*(d.centroids - self._xy()).T) <= pl.plan_radius_m
            cand = d.free & (near | (p_r > 0))
            cand[start] = True
        else:
            cand = d.free & (d.component == d.component[start])
        if parts.planner == "greedy":
            ps_cell = self._greedy_gains(t, cand)
        else:
            # P_S(X_l) with this sensor at cell l, less the constant P_S(X) (argmax and the
            # telescoping sum of eq. 23 do not depend on it): Delta P_S of every candidate at once
            ps_cell = coverage.cell_gains(X, 0, d.centroids, cand, pts, wts, self.prior, k=kk, n_theta=PLAN_N_THETA)
        if self.memory is not None and parts.planner == "eq23":
            # f_p is the intensity u, not normalised: Delta P_S becomes the expected number of
            # first detections, the unit of P_R times existence (agents.search_memory)
            ps_cell = np.where(cand, ps_cell * self.memory.mass(), ps_cell)
        try:
            if parts.rate:
                path = self._rate_channel(start, ps_cell, p_r, cand)
            else:
                path = planner.detection_channel(d, start, ps_cell, p_r, pl.w_s, pl.w_r, pl.w_d, candidates=cand)
        except PlanningError:
            self.stats["planning_failures"] += 1
            return
        goal = path[-1]
        self._set_waypoints_from(path, t, ("detect", goal))

    def _rate_channel(self, start: int, ps_cell: np.ndarray, p_r: np.ndarray, cand: np.ndarray) -> list[int]:
        """The channel whose expected detections per second are the most (agents.greedy.rate_goal)."""
        pl = self.scenario.planner
        vals = planner.detection_values(self.decomp, start, ps_cell, p_r, pl.w_s, pl.w_r, 0.0)
        gain = vals.value + pl.w_s * ps_cell[start]   # w_S G(f) + w_R sum of P_R along the channel
        speed = self._detect_speed() or self.spec.v_max_mps   # the speed held in detection mode (NAME@F)
        travel = np.hypot(*(self.decomp.centroids - self._xy()).T) / speed
        goal = greedy.rate_goal(gain, travel, pl.replan_period_s, start, cand)
        return vals.channel_to(goal)

    def _greedy_gains(self, t: float, cand: np.ndarray) -> np.ndarray:
        """memory-greedy: expected first detections per candidate cell, less what lower ids cover (agents.greedy)."""
        mem = self.memory
        assert mem is not None, "memory-greedy keeps a search memory"
        sc = self.scenario
        scans = max(1, round(sc.planner.replan_period_s / sc.game.dt_s))
        q = greedy.detect_probability(sc.sensing.p_d, scans)
        before = [g for sid, g in sorted(self.peer_goals.items())
                  if sid in self.peers and t - self.peers[sid].t_s <= POSE_STALE_S and sid not in self.link_down]
        if self._disks is None:  # which memory points each cell's FOV disk holds: fixed for the game
            self._disks = greedy.disk_matrix(self.decomp.centroids, mem.points, self.spec.fov_radius_m)
        return greedy.greedy_gains(self.decomp.centroids, cand, mem.points, mem.intensity(), self.spec.fov_radius_m,
                                   q, np.asarray(before, dtype=float).reshape(-1, 3), disks=self._disks)

    def _p_r(self, t: float) -> np.ndarray:
        """P_R per cell (eq. 21) from the C-targets of partially observed tracks this sensor can reach.

        Each C-target's share is weighted by its track's existence probability (the paper:
        "this probability can be obtained from the tracking algorithm"), so clutter-born
        tracks that fusion doubts attract no sensor.
        """
        pl = self.scenario.planner
        reach_m = self.spec.v_max_mps * pl.relevance_horizon_s
        polys = []
        weights = []
        here = self._here()
        for tr in self.tracks:
            if tr.status != "partial":
                continue
            dt = max(0.0, t - self.tracks_t_s)
            px, py = tr.x_m + tr.vx_mps * dt, tr.y_m + tr.vy_mps * dt
            sigma = math.sqrt(max(tr.cov[0] + tr.cov[5], 0.0) / 2.0)
            # the C-target lies within (target reach + 2 sigma + FOV radius) of (px, py): one
            # out of reach by more than that is not built (the test below would drop it)
            extent_m = (self.scenario.targets.v_max_mps * pl.c_target_horizon_s + 2.0 * sigma
                        + self.spec.fov_radius_m)
            if math.hypot(px - here.x_m, py - here.y_m) - extent_m > reach_m + _FAR_SLACK_M:
                continue
            poly = c_target((px, py), (tr.vx_mps, tr.vy_mps), pl.c_target_horizon_s, self.spec.fov_radius_m,
                            pl.c_target_half_width_rad, self.scenario.targets.v_max_mps, position_sigma_m=2.0 * sigma)
            if poly.distance(_point(self._xy())) <= reach_m:
                polys.append(poly)
                weights.append(tr.existence)
        p_r = np.zeros(self.decomp.n_cells)
        for poly, w in zip(polys, weights, strict=True):
            p_r += w * observation_labels(self.decomp, [poly])[0]   # eq. (21) times the track's existence
        return p_r

    def _plan_sweep(self, t: float, start: int) -> None:
        if self._sweep is None:
            self._sweep = self._sweep_pattern()
        if (len(self.waypoints) and self.plan_key[:1] == ("sweep",)
                and np.hypot(*(self.waypoints[-1] - self._xy())) > self.params.accept_radius_m * 2):
            self.last_plan_t = t
            return
        target = self._sweep[self._sweep_i % len(self._sweep)]
        self._sweep_i += 1
        goal = self.decomp.cell_of(target)
        if goal < 0 or self.decomp.component[goal] != self.decomp.component[start]:
            return
        self._channel_to(start, goal, t, ("sweep", self._sweep_i))

    def _sweep_pattern(self) -> np.ndarray:
        """Boustrophedon lanes of an own vertical strip (strips split by sensor order)."""
        ids = [s.id for s in self.scenario.sensors]
        n, k = len(ids), ids.index(self.id)
        L = self.scenario.aoi.size_m
        lo, hi = k * L / n, (k + 1) * L / n
        lane = max(self.spec.fov_radius_m * 1.5, 1.0)
        xs = np.arange(lo + lane / 2, hi, lane) if hi - lo > lane else np.array([(lo + hi) / 2])
        pts = []
        for j, x in enumerate(xs):
            ys = (L * 0.05, L * 0.95) if j % 2 == 0 else (L * 0.95, L * 0.05)
            pts += [(x, ys[0]), (x, ys[1])]
        return np.asarray(pts)

    def _channel_to(self, start: int, goal: int, t: float, key: PlanKey) -> None:
        try:
            path = planner.shortest_channel(self.decomp, start, goal)
        except PlanningError:
            self.stats["planning_failures"] += 1
            return
        self._set_waypoints_from(path, t, key)

    def _set_waypoints_from(self, path: Sequence[int], t: float, key: PlanKey,
                            end_xy: np.ndarray | None = None) -> None:
        wps = self.decomp.path_to_waypoints(path, start_xy=self._xy(), end_xy=end_xy, shortcut=True)
        if len(wps) > 1:
            wps = wps[1:]  # the first point is where we stand
        self._set_plan(wps, t, key)

    # ------------------------------------------------------------------ pursuit mode
    def _plan_pursuit(self, t: float) -> None:
        a = self.assignment
        if a is None:
            return  # pursuit mode comes with an assignment
        tr = next((x for x in self.tracks if x.track_id == a.track_id), None)
        if tr is None:  # no estimate yet: head for the coordinator's interception point
            self._pursue_to(np.array([a.goal_x_m, a.goal_y_m]), t, a.track_id)
            return
        dt = max(0.0, t - self.tracks_t_s)
        p_t = np.array([tr.x_m + tr.vx_mps * dt, tr.y_m + tr.vy_mps * dt])
        v_t = np.array([tr.vx_mps, tr.vy_mps])
        me = self._xy()
        v_p = self.spec.v_max_mps
        eps = self.scenario.game.capture_radius_m
        if np.hypot(*(p_t - me)) <= DIRECT_APPROACH_M and self._clear(me, p_t):
            self._set_plan((p_t + v_t * LEAD_S)[None, :], t, ("pursue", tr.track_id, "direct"))
            return
        try:
            if self.spec.is_ugv:
                length = functools.partial(planner.channel_length_m, self.decomp, me, shortcut=True)
                _t, delta = intercept_on_graph(length, v_p, p_t, v_t, capture_radius_m=eps,
                                               t_max_s=self.scenario.game.t_max_s, pursuer_xy=me)
            else:
                _t, delta = intercept_time(me, v_p, p_t, v_t, capture_radius_m=eps)
        except (NoIntercept, PlanningError):
            delta = p_t
        self._pursue_to(np.asarray(delta, dtype=float), t, tr.track_id)

    def _pursue_to(self, goal: np.ndarray, t: float, track_id: int) -> None:
        L = self.scenario.aoi.size_m
        goal = np.clip(goal, 0.0, L)
        try:
            path = planner.pursuit_channel(self.decomp, self._xy(), goal)
        except PlanningError:
            self.stats["planning_failures"] += 1
            return
        self._set_waypoints_from(path, t, ("pursue", track_id), end_xy=goal)

    def _clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        if not self.spec.is_ugv:
            return True
        return bool(self.decomp.segments_clear(a[None, :], b[None, :])[0])

    # ------------------------------------------------------------------ control
    def _control(self) -> tuple[float, float]:
        if not len(self.waypoints):
            return 0.0, 0.0
        here = self._here()
        pose = (here.x_m, here.y_m, here.heading_rad)
        others = np.array([[p.x_m, p.y_m] for sid, p in sorted(self.peers.items())
                           if p.is_ugv and here.t_s - p.t_s <= POSE_STALE_S]).reshape(-1, 2)
        v, w, self.wp_index = follow_channel(pose, self.waypoints, self.wp_index, self.obstacles, others, self.params)
        cap = self._detect_speed() if self.mode == "detect" else None
        return (float(v) if cap is None else min(float(v), cap)), float(w)

    def _detect_speed(self) -> float | None:
        """The speed held in detection mode (a strategy's NAME@F: F x the top speed); None for the top speed."""
        f = self.parts.detect_speed
        return None if f >= 1.0 else f * self.spec.v_max_mps


def _point(xy: np.ndarray) -> shapely.Point:
    return shapely.Point(float(xy[0]), float(xy[1]))
