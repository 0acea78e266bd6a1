"""The fusion / coordinator node (docs/architecture.md "fusion").

Keeps the Kalman tracks from detections alone (never truth), labels them partially or
fully observed (k distinct sensors), computes the initial deployment X0* (eq. 22) in the
first round, and is the upper-level controller: one pursuer per confirmed, fully observed
track, chosen for the least capture time (interception by Newton's method along the
pursuer's shortest obstacle-free channel on its own G_i), reassigned on capture or when a
pursuer is lost (its liveliness token goes away); the pursuers those leave free go for the
confirmed partial tracks (``fusion.assignment.assign_tiered``; every strategy but the
faithful ``paper``). The strategy (``protocol.strategies.PARTS``) also says whether X0* is
used and which k makes a track fully observed.

Every :class:`Detection` is a scan: its sensor pose and FOV radius are where the sensor
looked, so a scan without points still tells the tracker that the tracks inside that
disk were missed (negative information, ``fusion/existence.py``). Detections are what the
lockstep ready rule delivers at tick n: the agents' messages stamped t_{n-1}, so the
multi-process game sees exactly the same scans as the in-process one.

Without sim's world (``world = "external"``, docs/external-world.md) nobody knows the truth:
a UGV declares a capture of its track (:class:`DeclaredEvent` on ``sensor/<i>/capture``) and
fusion retires that very track; fusion itself declares the escape of a confirmed track whose
estimate left the AOI through an open edge (:func:`open_edges`) on ``fusion/escape``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from agents import coverage, planner
from agents.inputs import decomposition_for, free_points_for, track_prior
from agents.intercept import NoIntercept, intercept_on_graph
from agents.planner import PlanningError
from fusion.assignment import assign_tiered, partial_candidates, pursuit_candidates
from fusion.base import Measurement, Scan, Track
from fusion.placement import optimal_deployment
from fusion.tracker import MultiTargetTracker, TrackerConfig, free_area_m2
from protocol import keys
from protocol import rng as streams
from protocol.lockstep import Outgoing
from protocol.messages import (
    Assignment,
    DeclaredEvent,
    Detection,
    Envelope,
    LinkStatus,
    Pose,
    Presence,
    Tick,
    Tracks,
    TrackState,
    WorldEvent,
)
from protocol.scenario import Scenario
from protocol.strategies import DEFAULT_STRATEGY, parts_of

CAPTURE_MATCH_M = 6.0   # a capture removes the closest track within this of the capturer


def _deployment(scenario: Scenario) -> np.ndarray:
    sc = scenario
    pts, wts = free_points_for(sc)
    coarse = sc.placement.grid_m
    if coarse != sc.planner.ps_spacing_m:
        pts, wts = coverage.free_space_points(sc.aoi.size_m, coarse, sc.obstacle_arrays())
    radii = np.array([s.fov_radius_m for s in sc.sensors])
    clearance = np.array([s.radius_m if s.is_ugv else np.nan for s in sc.sensors])
    x0 = np.array([[s.x_m, s.y_m] for s in sc.sensors])
    rng = streams.deployment_stream(sc.game.seed)  # X0* multistart: the scenario seed only (protocol.rng)
    return optimal_deployment(radii, sc.aoi.size_m, pts, wts, track_prior(sc), k=sc.planner.ps_k,
                              obstacles=sc.obstacle_arrays(), clearance_m=clearance, x0=x0, rng=rng,
                              maxiter=sc.placement.maxiter)


def deployment(scenario: Scenario, strategy: str = DEFAULT_STRATEGY) -> dict[int, tuple[float, float]]:
    """X0* per sensor id (eq. 22), or the scenario's positions when placement is 'given' or the
    strategy does without X0* (``memory-greedy``, ``paper-memory-no-x0``: ``protocol.strategies``)."""
    if scenario.placement.mode == "given" or not parts_of(strategy).x0:
        return {s.id: (s.x_m, s.y_m) for s in scenario.sensors}
    # X0* depends on the scenario alone; it takes a fraction of a second (compiled P_S), so it
    # is computed by each node that asks, with no module-level cache (docs/architecture.md rule 7)
    xy = _deployment(scenario)
    return {s.id: (float(xy[j, 0]), float(xy[j, 1])) for j, s in enumerate(scenario.sensors)}


def open_edges(scenario: Scenario) -> frozenset[str]:
    """The AOI edges a target may leave through (``west``, ``east``, ``south``, ``north``).

    Every edge, but with ``targets.exit = "far"`` the two lateral ones (walls: targets leave
    through the edge opposite their entry, or back through it).

    >>> from protocol.scenario import load
    >>> sorted(open_edges(load("deploy/scenarios/small.toml")))   # entry west, exit far
    ['east', 'west']
    """
    t = scenario.targets
    if t.exit != "far":
        return frozenset(("west", "east", "south", "north"))
    return frozenset(("west", "east") if t.entry in ("west", "east") else ("south", "north"))


def escaped_through(x_m: float, y_m: float, vx_mps: float, vy_mps: float, size_m: float, edges: frozenset[str],
                    margin_m: float = 0.0) -> str | None:
    """The open edge an estimate has left the AOI ``[0, L]^2`` through (None: it has not).

    Past the edge by more than ``margin_m`` and moving outward: a target that has just
    entered through an open edge is estimated beyond it at times (noise) but moves in.

    >>> edges = frozenset({"east", "west"})
    >>> escaped_through(61.0, 30.0, 0.3, 0.0, 60.0, edges), escaped_through(30.0, 61.0, 0.0, 0.3, 60.0, edges)
    ('east', None)
    >>> escaped_through(-0.5, 30.0, 0.3, 0.0, 60.0, edges)   # just entered from the west, heading east
    """
    past = (("west", -x_m, -vx_mps), ("east", x_m - size_m, vx_mps), ("south", -y_m, -vy_mps),
            ("north", y_m - size_m, vy_mps))
    return next((e for e, beyond, outward in past if e in edges and beyond > margin_m and outward > 0.0), None)


class FusionNode:
    """Tracks, track status, X0*, pursuit assignment (no I/O)."""

    name = "fusion"
    #: rebuilt from the scenario by the constructor, not checkpointed (protocol.checkpoint)
    CHECKPOINT_DERIVED = ("scenario",)

    def __init__(self, scenario: Scenario, strategy: str = DEFAULT_STRATEGY, world: str = "sim") -> None:
        if world not in keys.WORLDS:
            raise ValueError(f"world: expected one of {keys.WORLDS}, got {world!r}")
        self.world = world
        self.edges = open_edges(scenario)
        self.declared_gone: set[int] = set()      # track ids declared captured or escaped (world outside)
        self.scenario = scenario
        self.strategy = strategy
        parts = parts_of(strategy)
        # ablation paper-memory-k1: a track is fully observed (pursued) from one sensor's detections
        self.k = 1 if parts.k1 else scenario.game.k
        self.pursue_partial = parts.pursue_partial
        self.tracker = MultiTargetTracker(TrackerConfig.from_scenario(scenario, k=self.k))
        self.ugv_ids = [s.id for s in scenario.ugvs]
        self.poses: dict[int, Pose] = {}
        self.alive: dict[int, bool] = {}          # from liveliness (absent: assumed alive)
        # the lockstep clock waits for these while they are away (sim.serve): never counted as lost
        self.required = frozenset(s.id for s in scenario.sensors if not s.may_be_lost)
        self.link_down: set[int] = set()
        self.assigned: dict[int, int] = {}        # track id -> sensor id
        self.intercepts: dict[int, tuple[float, float]] = {}
        self.captured_by: dict[int, int] = {}     # sensor id -> count
        self.deployed = False
        self.targets_gone: set[int] = set()       # target ids captured or escaped (world events)
        self.free_area_m2 = free_area_m2(scenario)
        self.stats = {"measurements": 0, "scans": 0, "captures_matched": 0, "captures_unmatched": 0,
                      "reassignments": 0, "captures_declared": 0, "escapes_declared": 0}

    def subscriptions(self) -> Sequence[str]:
        base = ("sensor/*/detection", "sensor/*/pose", "sensor/*/status", keys.EVENT)
        return (*base, "sensor/*/capture") if self.world == "external" else base

    # ------------------------------------------------------------------ tick
    def on_tick(self, tick: Tick, inbox: Sequence[tuple[str, Envelope]]) -> list[Outgoing]:
        by_time: dict[float, list[Measurement]] = {}
        scans_at: dict[float, list[Scan]] = {}
        captures: list[WorldEvent] = []
        declared: list[DeclaredEvent] = []
        for rel, env in inbox:
            msg = env.msg
            sid = keys.sensor_id_of(rel)
            if isinstance(msg, Detection) and sid == msg.sensor_id:
                for j, (x, y) in enumerate(msg.points):
                    by_time.setdefault(msg.t_s, []).append(Measurement(
                        t_s=msg.t_s, sensor_id=msg.sensor_id, x_m=x, y_m=y, sigma_m=msg.sigma_m,
                        sensor_x_m=msg.sensor_x_m, sensor_y_m=msg.sensor_y_m, fov_radius_m=msg.fov_radius_m,
                        detection_id=j))
                by_time.setdefault(msg.t_s, [])
                # the scan itself, points or not: where this sensor looked (p_d, clutter: the scenario's)
                scans_at.setdefault(msg.t_s, []).append(Scan(msg.t_s, msg.sensor_id, msg.sensor_x_m, msg.sensor_y_m,
                                                             msg.fov_radius_m))
            elif isinstance(msg, WorldEvent) and msg.kind == "escape":
                self.targets_gone.add(msg.target_id)
            elif isinstance(msg, Pose) and sid == msg.sensor_id:
                prev = self.poses.get(sid)
                if prev is None or msg.t_s >= prev.t_s:
                    self.poses[sid] = msg
            elif isinstance(msg, WorldEvent) and msg.kind == "capture" and msg.target_id >= 0:
                captures.append(msg)   # (a declared capture's event, target -1, was handled from its declaration)
            elif (isinstance(msg, DeclaredEvent) and msg.kind == "capture" and sid == msg.sensor_id
                  and self.world == "external" and sid in self.ugv_ids):
                declared.append(msg)
            elif isinstance(msg, LinkStatus) and sid == msg.sensor_id:
                (self.link_down.add if msg.state == "down" else self.link_down.discard)(sid)
            elif isinstance(msg, Presence) and msg.role == "sensor" and msg.node_id.isdigit():
                if msg.alive or int(msg.node_id) not in self.required:
                    self.alive[int(msg.node_id)] = msg.alive
        for ev in captures:
            self.targets_gone.add(ev.target_id)
        fresh: dict[int, DeclaredEvent] = {}   # declared captures of tracks not declared before (first claim wins)
        for d in declared:
            if d.track_id not in self.declared_gone and d.track_id not in fresh:
                fresh[d.track_id] = d
        self.declared_gone.update(fresh)
        # rho of new tracks: the targets still in the game over the free area
        n_active = self.scenario.targets.count - len(self.targets_gone) - len(self.declared_gone)
        self.tracker.new_target_density_m2 = max(n_active, 1) / self.free_area_m2
        for t in sorted(by_time):
            ms = by_time[t]
            self.stats["measurements"] += len(ms)
            self.stats["scans"] += len(scans_at.get(t, ()))
            if self.tracker.t_s is None or t >= self.tracker.t_s:
                self.tracker.step(t, ms, scans_at.get(t, ()))
        for ev in captures:
            self._on_capture(ev)
        for d in fresh.values():
            self._on_declared_capture(d)

        out: list[Outgoing] = []
        t = tick.t_s
        if not self.deployed:
            self.deployed = True
            for sid, (x, y) in sorted(deployment(self.scenario, self.strategy).items()):
                out.append((keys.sensor(sid, "assignment"),
                            Assignment(sensor_id=sid, t_s=t, mode="deploy", track_id=-1, goal_x_m=x, goal_y_m=y)))
            out.append((keys.TRACKS, Tracks(t_s=t, tracks=())))
            return out

        trk = self.tracker
        tracks = trk.predict_to(t) if trk.t_s is not None and t >= trk.t_s else trk.tracks
        if self.world == "external":
            tracks, escapes = self._escapes(t, tracks)
            out += escapes
        self._assign(tracks)
        out.append((keys.TRACKS, Tracks(t_s=t, tracks=tuple(self._track_msg(tr) for tr in tracks))))
        pursuing = {sid: tid for tid, sid in self.assigned.items()}
        for s in self.scenario.sensors:
            if s.id in pursuing:
                tid = pursuing[s.id]
                gx, gy = self.intercepts.get(tid, (0.0, 0.0))
                a = Assignment(sensor_id=s.id, t_s=t, mode="pursue", track_id=tid, goal_x_m=gx, goal_y_m=gy)
            else:
                p = self.poses.get(s.id)
                a = Assignment(sensor_id=s.id, t_s=t, mode="detect", track_id=-1,
                               goal_x_m=p.x_m if p else s.x_m, goal_y_m=p.y_m if p else s.y_m)
            out.append((keys.sensor(s.id, "assignment"), a))
        return out

    # ------------------------------------------------------------------ captures
    def _on_capture(self, ev: WorldEvent) -> None:
        """Drop the captured target's track: the capturer's own track if close, else the closest."""
        sid = ev.sensor_id
        pose = self.poses.get(sid)
        tracks = self.tracker.tracks
        mine = [tid for tid, s in self.assigned.items() if s == sid]
        candidates = []
        for tr in tracks:
            if pose is None:
                continue
            d = math.hypot(tr.x[0] - pose.x_m, tr.x[1] - pose.y_m)
            if d <= CAPTURE_MATCH_M:
                candidates.append((0 if tr.track_id in mine else 1, d, tr.track_id))
        if candidates:
            tid = min(candidates)[2]
            self.tracker.remove(tid)
            self.assigned.pop(tid, None)
            self.stats["captures_matched"] += 1
        else:
            self.stats["captures_unmatched"] += 1
        for tid in mine:  # the capturer is free again either way
            if self.assigned.get(tid) == sid:
                self.assigned.pop(tid)

    def _on_declared_capture(self, d: DeclaredEvent) -> None:
        """A UGV declared its track captured (no world to say so): that track goes, the capturer is free."""
        self.stats["captures_declared"] += 1
        if self.tracker.remove(d.track_id):
            self.stats["captures_matched"] += 1
        else:
            self.stats["captures_unmatched"] += 1   # the track ended meanwhile (deleted, escaped)
        self.assigned.pop(d.track_id, None)
        for tid in [tid for tid, s in self.assigned.items() if s == d.sensor_id]:
            self.assigned.pop(tid)

    def _escapes(self, t: float, tracks: list[Track]) -> tuple[list[Track], list[Outgoing]]:
        """Confirmed tracks whose estimate (at ``t``) left the AOI through an open edge: retired and declared."""
        L = self.scenario.aoi.size_m
        kept: list[Track] = []
        out: list[Outgoing] = []
        for tr in tracks:
            x, y = float(tr.x[0]), float(tr.x[1])
            margin = math.sqrt(max(float(tr.P[0, 0] + tr.P[1, 1]), 0.0) / 2.0)   # one position std beyond the edge
            if (tr.confirmed and tr.track_id not in self.declared_gone
                    and escaped_through(x, y, float(tr.x[2]), float(tr.x[3]), L, self.edges, margin)):
                self.declared_gone.add(tr.track_id)
                self.stats["escapes_declared"] += 1
                self.tracker.remove(tr.track_id)
                self.assigned.pop(tr.track_id, None)
                out.append((keys.ESCAPE, DeclaredEvent(t_s=t, kind="escape", track_id=int(tr.track_id), sensor_id=-1,
                                                       x_m=x, y_m=y, distance_m=0.0, confirmed=False)))
            else:
                kept.append(tr)
        return kept, out

    # ------------------------------------------------------------------ assignment
    def _pursuers(self) -> list[tuple[int, tuple[float, float]]]:
        out = []
        for sid in self.ugv_ids:
            p = self.poses.get(sid)
            if p is None or not self.alive.get(sid, True):
                continue
            out.append((sid, (p.x_m, p.y_m)))
        return out

    def _capture_time(self, tracks: dict[int, Track], sid: int, tid: int) -> float:
        p = self.poses[sid]
        tr = tracks[tid]
        spec = self.scenario.sensor(sid)
        me = np.array([p.x_m, p.y_m])
        length = functools.partial(planner.channel_length_m, decomposition_for(self.scenario, sid), me, shortcut=True)
        try:
            t_c, delta = intercept_on_graph(length, spec.v_max_mps, tr.x[:2], tr.x[2:], pursuer_xy=me,
                                            capture_radius_m=self.scenario.game.capture_radius_m,
                                            t_max_s=self.scenario.game.t_max_s)
        except (NoIntercept, PlanningError):
            return math.inf
        self._candidate[(sid, tid)] = (float(delta[0]), float(delta[1]))
        return float(t_c)

    def _assign(self, tracks: list[Track]) -> None:
        by_id = {tr.track_id: tr for tr in tracks}
        tiers = [[(tr.track_id, tr.x[:2], tr.x[2:]) for tr in pursuit_candidates(tracks)]]
        if self.pursue_partial:  # the free pursuers also go for the confirmed partial tracks (fusion.assignment)
            tiers.append([(tr.track_id, tr.x[:2], tr.x[2:]) for tr in partial_candidates(tracks)])
        pursuers = self._pursuers()
        before = dict(self.assigned)
        self._candidate: dict[tuple[int, int], tuple[float, float]] = {}
        self.assigned = assign_tiered(tiers, pursuers, self.assigned, lambda s, t: self._capture_time(by_id, s, t))
        for tid, sid in self.assigned.items():
            if (sid, tid) in self._candidate:
                self.intercepts[tid] = self._candidate[(sid, tid)]
            elif tid in by_id:
                self.intercepts.setdefault(tid, (float(by_id[tid].x[0]), float(by_id[tid].x[1])))
        lost = [tid for tid, sid in before.items() if tid in self.assigned and self.assigned[tid] != sid]
        self.stats["reassignments"] += len(lost)
        for tid in list(self.intercepts):
            if tid not in self.assigned:
                del self.intercepts[tid]

    def _track_msg(self, tr: Track) -> TrackState:
        P = np.asarray(tr.P, dtype=float)
        return TrackState(track_id=int(tr.track_id), x_m=float(tr.x[0]), y_m=float(tr.x[1]), vx_mps=float(tr.x[2]),
                          vy_mps=float(tr.x[3]), cov=tuple(float(v) for v in P.reshape(16)), status=tr.status,
                          n_sensors=len(tr.sensors), n_updates=int(tr.n_updates),
                          last_update_t_s=float(tr.last_update_t_s), pursuer_id=self.assigned.get(tr.track_id, -1),
                          existence=float(tr.existence), confirmed=bool(tr.confirmed))
