"""The sim node: the only owner of ground truth (docs/architecture.md "Processes", rule 5).

Each round it takes the inputs of the previous round (UGV commands, UAV plans or
autopilot poses, the coordinator's deployment), advances the :class:`~sim.world.World`
by one tick, and publishes the world at the new time: every sensor's pose (UGVs, and
UAVs it flies itself), one raw observation per sensor, public events (capture, escape,
game over), the truth for the recorder, and last the :class:`Tick`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol import keys, rng
from protocol.lockstep import SIM, Outgoing, expect_counts
from protocol.messages import (
    Assignment,
    Cmd,
    Envelope,
    Observation,
    Plan,
    Pose,
    Tick,
    Truth,
    TruthSensor,
    TruthTarget,
    WorldEvent,
)
from protocol.scenario import Scenario
from sim.targets import MarkovTarget, TargetParams, spawn_targets
from sim.world import TARGET_PENDING, Event, UavSpec, UgvSpec, World

UAV_LINKS = ("sim", "mavlink")
WAYPOINT_ACCEPT_M = 1.0
EDGES = ("west", "east", "south", "north")


def arrival_times(scenario: Scenario, seed: int) -> list[float]:
    """When each target enters (target id order), on the tick grid.

    ``targets.arrival_rate_per_s = 0``: every target at t = 0. Otherwise a Poisson arrival
    process of that rate: target 0 enters at t = 0 and each next one an exponential gap
    (mean ``1 / rate``) after the previous, drawn from the arrivals stream; each time is
    rounded up to the next tick. A target whose time is at or after ``t_max`` never enters.
    """
    t = scenario.targets
    if t.count == 0:
        return []
    if t.arrival_rate_per_s <= 0.0:
        return [0.0] * t.count
    gaps = rng.arrival_stream(scenario.game.seed, seed).exponential(1.0 / t.arrival_rate_per_s, size=t.count - 1)
    dt = scenario.game.dt_s
    raw = np.concatenate([[0.0], np.cumsum(gaps)])
    return [round(math.ceil(a / dt - 1e-9) * dt, 9) for a in raw]


def side_walls(scenario: Scenario) -> list[np.ndarray]:
    """With ``targets.exit = "far"``: walls just outside the two lateral edges.

    Targets then leave the AOI only through the edge opposite their entry (a lateral wall
    makes them maneuver, as an obstacle does). The walls lie outside [0, L]^2, where no
    UGV can be anyway; planners and frames never see them.
    """
    if scenario.targets.exit != "far":
        return []
    L, w = scenario.aoi.size_m, 2.0
    if scenario.targets.entry in ("west", "east"):
        boxes = [(-w, -w, L + w, 0.0), (-w, L, L + w, L + w)]
    else:
        boxes = [(-w, -w, 0.0, L + w), (L, -w, L + w, L + w)]
    return [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) for x0, y0, x1, y1 in boxes]


def build_targets(scenario: Scenario, seed: int) -> tuple[list[MarkovTarget], list[np.random.Generator], list[float]]:
    """The scenario's targets at their entry, each with its own stream, and their arrival times.

    Target ``j`` is spawned from its own stream (``protocol.rng.target_stream``), which then
    drives its maneuvers: its whole path is fixed by the seed, whatever the sensors do.
    """
    t = scenario.targets
    params = TargetParams(v_min_mps=t.v_min_mps, v_max_mps=t.v_max_mps,
                          maneuver_interval_s=tuple(t.maneuver_interval_s), turn_max_rad=t.turn_max_rad)
    obstacles = scenario.obstacle_arrays()
    arrivals = arrival_times(scenario, seed)
    targets, streams = [], []
    for j in range(t.count):
        stream = rng.target_stream(scenario.game.seed, seed, j)
        edge = EDGES[int(stream.integers(4))] if t.entry == "any" else t.entry
        one = spawn_targets(1, params, scenario.aoi.size_m, edge, obstacles, stream, t0_s=arrivals[j],
                            heading_spread_rad=t.entry_heading_spread_rad)[0]
        one.target_id = j
        targets.append(one)
        streams.append(stream)
    return targets, streams, arrivals


def build_world(scenario: Scenario, seed: int, uav_link: str = "sim", ugv_link: str = "sim") -> World:
    """Map a scenario onto a :class:`World` (targets from :func:`build_targets`).

    A sensor whose link (``Scenario.links``: its own ``link``, else ``ugv_link`` / ``uav_link``)
    is ``"mavlink"`` is externally driven: its autopilot moves it, sim only takes its pose.
    """
    obstacles = scenario.obstacle_arrays()
    targets, streams, arrivals = build_targets(scenario, seed)
    links = scenario.links(ugv_link, uav_link)
    ugvs = [UgvSpec(sensor_id=s.id, x_m=s.x_m, y_m=s.y_m, theta_rad=s.heading_rad,
                    platform_xy=np.asarray(s.polygon, dtype=float),  # a UGV always has one (scenario check)
                    v_max_mps=s.v_max_mps, omega_max_radps=s.omega_max_radps, fov_radius_m=s.fov_radius_m,
                    externally_driven=(links[s.id] == "mavlink"))
            for s in scenario.ugvs]
    uavs = [UavSpec(sensor_id=s.id, x_m=s.x_m, y_m=s.y_m, alt_m=s.altitude_m, v_max_mps=s.v_max_mps,
                    accel_max_mps2=s.accel_max_mps2, fov_radius_m=s.fov_radius_m, climb_rate_mps=s.climb_rate_mps,
                    externally_driven=(links[s.id] == "mavlink"))
            for s in scenario.uavs]
    g, sn = scenario.game, scenario.sensing
    return World(scenario.aoi.size_m, obstacles + side_walls(scenario), targets, ugvs, uavs, g.capture_radius_m,
                 g.capture_timeframe_s, g.t_max_s, rng=rng.world_stream(g.seed, seed), p_d=sn.p_d,
                 noise_std_m=sn.noise_std_m, clutter_rate=sn.clutter_rate, cmd_timeout_s=2.0 * g.dt_s,
                 target_rngs=streams, arrival_t_s=arrivals)


@dataclass
class _UavPlan:
    waypoints: list[tuple[float, float]] = field(default_factory=list)
    index: int = 0
    speed_mps: float | None = None   # the Plan's speed (a strategy's NAME@F in detection mode), None: top speed


class SimNode:
    """Ground truth and the clock of one game."""

    name = SIM
    #: rebuilt by the constructor, not checkpointed (protocol.checkpoint; ``deploy.launch --resume``)
    CHECKPOINT_DERIVED = ("scenario", "world.obstacles_geom")

    def __init__(self, scenario: Scenario, seed: int, uav_link: str = "sim", ugv_link: str = "sim") -> None:
        for name, link in (("uav_link", uav_link), ("ugv_link", ugv_link)):
            if link not in UAV_LINKS:
                raise ValueError(f"{name}: expected one of {UAV_LINKS}, got {link!r}")
        self.scenario = scenario
        self.seed = int(seed)
        self.uav_link = uav_link
        self.ugv_link = ugv_link
        #: the sensors an autopilot moves (their poses come from their bridges, never from sim)
        self._mavlink = {sid for sid, link in scenario.links(ugv_link, uav_link).items() if link == "mavlink"}
        self.world = build_world(scenario, seed, uav_link, ugv_link)
        self.dt_s = scenario.game.dt_s
        self.seq = 0
        self.over = False
        self._plans = {s.id: _UavPlan() for s in scenario.uavs}
        self._deployed: set[int] = set()
        self._uav_ids = {s.id for s in scenario.uavs}
        self._ugv_ids = {s.id for s in scenario.ugvs}
        self._uav_alt = {s.id: s.altitude_m for s in scenario.uavs}
        self._last_pose_t: dict[int, float] = {}

    def subscriptions(self) -> Sequence[str]:
        return ("sensor/*/cmd", "sensor/*/plan", "sensor/*/pose", "sensor/*/assignment")

    # ------------------------------------------------------------------ rounds
    def start(self) -> list[Outgoing]:
        """The world at t0 and Tick 0."""
        out: list[Outgoing] = [(keys.EVENT, WorldEvent(t_s=self.world.t_s, kind="start", target_id=-1, sensor_id=-1))]
        out += self._publish_world([])
        return out + [(keys.CLOCK, self._tick(out, {}))]

    def advance(self, inbox: Sequence[tuple[str, Envelope]],
                peer_published: dict[str, int] | None = None) -> list[Outgoing]:
        """Apply the previous round's inputs, step the world, publish it and the next Tick.

        ``peer_published``: per key, what the nodes that acked the last round sent in it
        (from their Acks); announced in the Tick so every node can wait for it.
        """
        if self.over:
            return []
        cmds = self._apply_inputs(inbox)
        goals = self._uav_goals()
        events = self.world.step(self.dt_s, cmds, goals)
        self.seq += 1
        out = self._publish_world(events)
        if self.world.game_over:
            self.over = True
        out.append((keys.CLOCK, self._tick(out, peer_published or {})))
        return out

    # ------------------------------------------------------------------ helpers
    def _apply_inputs(self, inbox: Sequence[tuple[str, Envelope]]) -> dict[int, tuple[float, float]]:
        """The previous round's vehicle inputs: UGV commands (returned), UAV plans or poses, X0* (applied)."""
        cmds: dict[int, tuple[float, float]] = {}
        for rel, env in inbox:
            sid = keys.sensor_id_of(rel)
            msg = env.msg
            if sid is None or env.src == SIM:
                continue
            if isinstance(msg, Cmd) and msg.sensor_id == sid and sid in self._ugv_ids and sid not in self._mavlink:
                cmds[sid] = (msg.v_mps, msg.omega_radps)
            elif (isinstance(msg, Plan) and msg.sensor_id == sid and sid in self._uav_ids
                  and sid not in self._mavlink):
                self._plans[sid] = _UavPlan(list(msg.waypoints), 0, msg.speed_mps)
            elif isinstance(msg, Pose) and msg.sensor_id == sid and msg.source == "mavlink" and sid in self._mavlink:
                # a pose stamped ahead of the game (a bridge stamps with its own clock until its first
                # Tick) would hold back every later one: only poses up to the present count
                if self._last_pose_t.get(sid, -math.inf) <= msg.t_s <= self.world.t_s + 2.0 * self.dt_s:
                    self._last_pose_t[sid] = msg.t_s
                    x, y = self._clamp(msg.x_m, msg.y_m)
                    if sid in self._ugv_ids:   # captures are judged on the pose the rover reports
                        self.world.set_ugv_pose(sid, x, y, msg.heading_rad, msg.speed_mps)
                    else:
                        self.world.set_uav_pose(sid, x, y, msg.alt_m)
            elif isinstance(msg, Assignment) and msg.mode == "deploy" and msg.sensor_id == sid:
                self._deploy(sid, msg)
        return cmds

    def _clamp(self, x: float, y: float) -> tuple[float, float]:
        L = self.scenario.aoi.size_m
        return min(max(x, 0.0), L), min(max(y, 0.0), L)

    def _deploy(self, sid: int, msg: Assignment) -> None:
        """X0* (eq. 22) places the sensors before the game begins: only in the first round."""
        if sid in self._deployed or self.seq > 0:
            return
        self._deployed.add(sid)
        x, y = self._clamp(msg.goal_x_m, msg.goal_y_m)
        if sid in self._mavlink:
            return   # an autopilot's vehicle drives (flies) there itself
        if sid in self._ugv_ids:
            self.world.teleport_ugv(sid, x, y, self.scenario.sensor(sid).heading_rad)
        else:
            self.world.teleport_uav(sid, x, y, self._uav_alt[sid])

    def _uav_goals(self) -> dict[int, tuple[float, float]]:
        goals = {}
        state = self.world.uav_state
        for row, sid in enumerate(self.world.uav_ids):
            if int(sid) in self._mavlink:
                continue
            plan = self._plans[int(sid)]
            if not plan.waypoints:
                continue
            while plan.index < len(plan.waypoints) - 1:
                wx, wy = plan.waypoints[plan.index]
                if math.hypot(state[row, 0] - wx, state[row, 1] - wy) > WAYPOINT_ACCEPT_M:
                    break
                plan.index += 1
            goals[int(sid)] = plan.waypoints[plan.index]
            self.world.set_uav_speed(int(sid), plan.speed_mps)
        return goals

    def _tick(self, out: Sequence[Outgoing], peer_published: dict[str, int]) -> Tick:
        own: dict[str, int] = {}
        for rel, _ in out:
            own[rel] = own.get(rel, 0) + 1
        return Tick(seq=self.seq, t_s=round(self.seq * self.dt_s, 9), dt_s=self.dt_s,
                    expect=expect_counts(own, peer_published))

    def _publish_world(self, events: Sequence[Event]) -> list[Outgoing]:
        w = self.world
        t = round(self.seq * self.dt_s, 9)
        out = self._vehicle_poses(t)
        scans = w.observe()
        detected_by: dict[int, list[int]] = {}
        for scan in scans:
            sid = int(scan.sensor_index)
            pts = tuple((float(px), float(py)) for px, py in scan.z)
            out.append((keys.sensor(sid, "observation"), Observation(sensor_id=sid, t_s=t, scan=self.seq, points=pts)))
            for j in scan.truth_index:
                if j >= 0:
                    detected_by.setdefault(int(j), []).append(sid)
        for ev in events:
            out.append((keys.EVENT, WorldEvent(t_s=t, kind=ev.kind, target_id=int(ev.target_id),
                                               sensor_id=int(ev.sensor_id))))
        states = {0: "active", 1: "captured", 2: "escaped"}
        targets = []
        xy, hd, sp = w.target_xy, w.target_heading_rad, w.target_speed_mps
        for j, tid in enumerate(w.target_ids):
            if w.target_status[j] == TARGET_PENDING:
                continue  # not in the game yet
            targets.append(TruthTarget(target_id=int(tid), x_m=float(xy[j, 0]), y_m=float(xy[j, 1]),
                                       heading_rad=float(hd[j]), speed_mps=float(sp[j]),
                                       state=states.get(int(w.target_status[j]), "active"),
                                       detected_by=tuple(sorted(detected_by.get(j, ())))))
        sensors = [TruthSensor(sensor_id=int(sid), x_m=float(w.ugv_pose[r, 0]), y_m=float(w.ugv_pose[r, 1]),
                               heading_rad=float(w.ugv_pose[r, 2])) for r, sid in enumerate(w.ugv_ids)]
        sensors += [TruthSensor(sensor_id=int(sid), x_m=float(w.uav_state[r, 0]), y_m=float(w.uav_state[r, 1]),
                                heading_rad=0.0) for r, sid in enumerate(w.uav_ids)]
        sensors.sort(key=lambda s: s.sensor_id)
        out.append((keys.TRUTH, Truth(t_s=t, targets=tuple(targets), sensors=tuple(sensors))))
        return out

    def _vehicle_poses(self, t: float) -> list[Outgoing]:
        """The poses of the vehicles this node moves: every sensor no autopilot moves (its bridge publishes those)."""
        w = self.world
        out: list[Outgoing] = []
        for row, sid in enumerate(w.ugv_ids):
            if int(sid) in self._mavlink:
                continue   # its bridge publishes its pose
            x, y, th = w.ugv_pose[row]
            v = float(abs(w.ugv_speed_mps[row]))
            out.append((keys.sensor(int(sid), "pose"),
                        Pose(sensor_id=int(sid), t_s=t, x_m=float(x), y_m=float(y), heading_rad=float(th), alt_m=0.0,
                             speed_mps=v, source="sim")))
        for row, sid in enumerate(w.uav_ids):
            if int(sid) not in self._mavlink:
                x, y, alt, vx, vy = w.uav_state[row]
                out.append((keys.sensor(int(sid), "pose"),
                            Pose(sensor_id=int(sid), t_s=t, x_m=float(x), y_m=float(y),
                                 heading_rad=float(math.atan2(vy, vx)) if vx or vy else 0.0,
                                 alt_m=float(alt), speed_mps=float(math.hypot(vx, vy)), source="sim")))
        return out
