"""The game's messages as Foxglove draws them: ``foxglove.SceneUpdate``, ``FrameTransforms``,
``LocationFix``, ``Log`` and plottable JSON series. Pure: no server, no file, no bus.

:class:`GameView` folds the game's messages (``(rel_key, Envelope)``, the same stream the
recorder sees) into what the paper's figures show and turns it into :class:`ViewMessage` s:

==============================  =============================================================
``/viz/scene/world``            AOI border and obstacles (black extruded polygons), static
``/viz/scene/sensors``          sensors coloured by mode (red: UGV detecting, green: UGV
                                pursuing, purple: UAV), FOV disks and rims, labels
``/viz/scene/targets``          true targets (``world/truth``; display only), blue triangles,
                                grey once captured or escaped
``/viz/scene/tracks``           fusion's Kalman tracks: estimate, 2-sigma covariance ellipse,
                                velocity arrow (10 s of motion), history
``/viz/scene/c_targets``        C-targets of partially observed tracks (Def. 10, Prop. 1)
``/viz/scene/plans``            each sensor's planned channel (its waypoints)
``/viz/scene/detections``       detections of the last few seconds, yellow diamonds
``/viz/tf``                     ``aoi`` -> ``sensor_<i>`` / ``target_<j>`` (FrameTransforms)
``/viz/map/sensor/<i>``         WGS84 position of each sensor (LocationFix, Map panel)
``/viz/map/target/<j>``         ... and of each true target
``/viz/events``                 captures, escapes, start, game over (Log)
``/viz/metrics``                JSON: captured / escaped / active counts, tracks, pursuers,
                                detections, P_S (eq. 19; sampled as ``metrics.json`` does)
==============================  =============================================================

Frames: every scene entity is in frame ``aoi`` (x east, y north, metres, z up; docs/architecture.md
rule 4). WGS84 goes through the scenario's geodetic origin (:mod:`protocol.frames`).

One *frame* of the dynamic topics is made per game tick: :meth:`GameView.feed` returns it
when game time moves past a ``world/truth`` stamp (so the frame of tick t holds every message
stamped up to t, fusion's tracks of that round included), :meth:`GameView.flush` at the end.
A live view may skip frames (``throttle``); a record keeps them all. Each dynamic
``SceneUpdate`` first deletes the topic's previous entities, then adds the current ones.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove.messages as fm
import numpy as np
import shapely

from protocol import keys
from protocol.frames import GeoFrame
from protocol.messages import (
    Assignment,
    Detection,
    Envelope,
    Plan,
    Pose,
    Tracks,
    TrackState,
    Truth,
    TruthTarget,
    WorldEvent,
)
from protocol.scenario import Scenario
from sim.snapshots import COLOURS, TrackView, c_target_region
from viz import geometry as geo

__all__ = [
    "FRAME", "TOPICS", "ViewMessage", "GameView", "convert_record", "metrics_schema", "map_topic",
    "sensor_colour", "timestamp",
]

FRAME = "aoi"
T_WORLD = "/viz/scene/world"
T_SENSORS = "/viz/scene/sensors"
T_TARGETS = "/viz/scene/targets"
T_TRACKS = "/viz/scene/tracks"
T_CTARGETS = "/viz/scene/c_targets"
T_PLANS = "/viz/scene/plans"
T_DETECTIONS = "/viz/scene/detections"
T_TF = "/viz/tf"
T_EVENTS = "/viz/events"
T_METRICS = "/viz/metrics"
SCENE_TOPICS = (T_WORLD, T_SENSORS, T_TARGETS, T_TRACKS, T_CTARGETS, T_PLANS, T_DETECTIONS)
TOPICS = (*SCENE_TOPICS, T_TF, T_EVENTS, T_METRICS)

ARROW_S = 10.0          # a velocity arrow shows this many seconds of estimated motion (as sim.render)
P_S_EVERY_S = 10.0      # P_S samples, as metrics.json's "p_s"
N_SIGMA = 2.0           # covariance ellipses: 2-sigma
HISTORY_POINTS = 120    # a track's history line: its last estimates (one a tick)


def map_topic(kind: str, ident: int) -> str:
    """``/viz/map/sensor/3``: the LocationFix topic of one sensor or target."""
    return f"/viz/map/{kind}/{int(ident)}"


def timestamp(t_s: float) -> fm.Timestamp:
    ns = int(round(float(t_s) * 1e9))
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def sensor_colour(platform: str, mode: str) -> str:
    """The paper's colour code: red UGV detecting, green UGV pursuing, purple UAV."""
    if platform != "ugv":
        return COLOURS["uav"]
    return COLOURS["ugv_pursue"] if mode == "pursue" else COLOURS["ugv_detect"]


@dataclass(frozen=True)
class ViewMessage:
    """One message for Foxglove: a ``foxglove.messages`` object (protobuf) or a JSON dict."""

    topic: str
    t_s: float
    message: Any
    json_schema: dict[str, Any] | None = None   # set for JSON messages

    @property
    def log_time_ns(self) -> int:
        return int(round(self.t_s * 1e9))

    @property
    def schema_name(self) -> str:
        if self.json_schema is not None:
            return str(self.json_schema.get("title", self.topic))
        return str(type(self.message).get_schema().name)


def metrics_schema() -> dict[str, Any]:
    """The JSON schema of ``/viz/metrics`` (every field a number, for the Plot panel)."""
    num = {"type": "number"}
    count = {"type": "integer", "minimum": 0}
    props = {"t_s": num, "targets": count, "active": count, "captured": count, "escaped": count,
             "tracks": count, "tracks_full": count, "tracks_partial": count, "pursuing": count,
             "detections": count, "detections_recent": count, "p_s": num, "p_s_t_s": num}
    return {"type": "object", "title": "mtt.GameMetrics",
            "description": "game counters per tick; p_s is P_S (eq. 19) at its latest sample p_s_t_s",
            "properties": props, "required": ["t_s", "captured", "escaped", "active"]}


def _colour(hex_colour: str, alpha: float = 1.0) -> fm.Color:
    r, g, b, a = geo.hex_rgba(hex_colour, alpha)
    return fm.Color(r=r, g=g, b=b, a=a)


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> fm.Pose:
    qx, qy, qz, qw = geo.yaw_quaternion(yaw)
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                   orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))


def _points(xyz: np.ndarray) -> list[fm.Point3]:
    return [fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(xyz, float).reshape(-1, 3)]


def _xy_at(xy: np.ndarray, z: float) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), float(z))])


def _text(x: float, y: float, z: float, text: str, colour: str, size: float) -> fm.TextPrimitive:
    return fm.TextPrimitive(pose=_pose(x, y, z), billboard=True, font_size=size, scale_invariant=True,
                            color=_colour(colour), text=text)


def _kv(**items: Any) -> list[fm.KeyValuePair]:
    return [fm.KeyValuePair(key=k, value=str(v)) for k, v in items.items()]


@dataclass
class _SensorState:
    x_m: float
    y_m: float
    heading_rad: float
    alt_m: float
    mode_assign: str | None = None
    mode_plan: str | None = None
    plan: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    plan_alt_m: float = 0.0

    @property
    def mode(self) -> str:
        return self.mode_assign or self.mode_plan or "idle"


class GameView:
    """Fold a game's messages into Foxglove messages (one frame per tick).

    Parameters
    ----------
    scenario : Scenario
    detection_window_s : float
        Detections younger than this are drawn.
    p_s : bool
        Compute P_S (eq. 19) every ``P_S_EVERY_S`` of game time from the sensors' poses,
        exactly as ``metrics.json``'s ``p_s`` series (same points, prior and k).
    """

    def __init__(self, scenario: Scenario, *, detection_window_s: float = 5.0, p_s: bool = True) -> None:
        self.scenario = scenario
        self.L = float(scenario.aoi.size_m)
        self.geo = GeoFrame.from_origin(scenario.aoi.origin)
        self.detection_window_s = float(detection_window_s)
        self._by_id = {s.id: s for s in scenario.sensors}
        self.sensors = {s.id: _SensorState(s.x_m, s.y_m, s.heading_rad, 0.0 if s.is_ugv else s.altitude_m)
                        for s in scenario.sensors}
        self._pose_xy: dict[int, tuple[float, float]] = {}   # sensors' Pose messages only (as metrics)
        self.targets: dict[int, TruthTarget] = {}
        self.captured: set[int] = set()
        self.escaped: set[int] = set()
        self.tracks: tuple[TrackState, ...] = ()
        self._history: dict[int, list[tuple[float, float]]] = {}
        self._detections: deque[tuple[float, float, float]] = deque()
        self.n_detections = 0
        self.t_s = 0.0
        self._pending: float | None = None      # a truth stamp whose frame is not made yet
        self._p_s_on = p_s
        self._p_s_next = 0.0
        self.p_s: list[tuple[float, float]] = []  # (t_s, P_S) samples so far
        self._p_s_model: Any = None
        self.frames = 0
        # display sizes: real where it is visible, else a fraction of the AOI
        self._glyph_m = max(0.015 * self.L, 0.5)
        self.obstacle_height_m = 0.03 * self.L

    # ------------------------------------------------------------------ input
    def feed(self, rel: str, env: Envelope, *, frame: bool = True) -> list[ViewMessage]:
        """Take one message; returns the events it raises and, when game time moved past a
        truth stamp, that tick's frame (``frame=False``: hold it, e.g. to throttle a live view)."""
        out: list[ViewMessage] = []
        t = env.t_s
        if self._pending is not None and t > self._pending + 1e-9:
            if frame:
                out += self.frame(self._pending)
            self._pending = None
        msg = env.msg
        sid = keys.sensor_id_of(rel)
        if rel == keys.TRUTH and isinstance(msg, Truth):
            for tt in msg.targets:
                self.targets[tt.target_id] = tt
                if tt.state == "captured":
                    self.captured.add(tt.target_id)
                elif tt.state == "escaped":
                    self.escaped.add(tt.target_id)
            for ts in msg.sensors:
                st = self.sensors.get(ts.sensor_id)
                if st is not None:
                    st.x_m, st.y_m, st.heading_rad = ts.x_m, ts.y_m, ts.heading_rad
            self._pending = msg.t_s if self._pending is None else max(self._pending, msg.t_s)
        elif rel == keys.TRACKS and isinstance(msg, Tracks):
            self.tracks = msg.tracks
            live = {tr.track_id for tr in msg.tracks}
            for tid in list(self._history):
                if tid not in live:
                    del self._history[tid]
            for tr in msg.tracks:
                self._history.setdefault(tr.track_id, []).append((tr.x_m, tr.y_m))
        elif rel == keys.EVENT and isinstance(msg, WorldEvent):
            out.append(self._event(msg))
            if msg.kind == "capture" and msg.target_id >= 0:
                self.captured.add(msg.target_id)
            elif msg.kind == "escape" and msg.target_id >= 0:
                self.escaped.add(msg.target_id)
        elif sid is not None and sid in self.sensors:
            st = self.sensors[sid]
            if isinstance(msg, Pose) and rel.endswith("/pose"):
                st.x_m, st.y_m, st.heading_rad, st.alt_m = msg.x_m, msg.y_m, msg.heading_rad, msg.alt_m
                self._pose_xy[sid] = (msg.x_m, msg.y_m)
            elif isinstance(msg, Assignment) and rel.endswith("/assignment"):
                st.mode_assign = msg.mode
            elif isinstance(msg, Plan) and rel.endswith("/plan"):
                st.mode_plan = msg.mode
                st.plan = np.asarray(msg.waypoints, dtype=float).reshape(-1, 2)
                st.plan_alt_m = msg.alt_m
            elif isinstance(msg, Detection) and rel.endswith("/detection"):
                for px, py in msg.points:
                    self._detections.append((msg.t_s, px, py))
                self.n_detections += len(msg.points)
        self.t_s = max(self.t_s, t)
        return out

    def flush(self) -> list[ViewMessage]:
        """The frame still held (the last tick's), if any."""
        if self._pending is None:
            return []
        t, self._pending = self._pending, None
        return self.frame(t)

    @property
    def pending(self) -> bool:
        return self._pending is not None

    # ------------------------------------------------------------------ events
    def _event(self, ev: WorldEvent) -> ViewMessage:
        if ev.kind == "capture":
            text = f"target {ev.target_id} captured by sensor {ev.sensor_id} at t = {ev.t_s:.1f} s"
            level = fm.LogLevel.Info
        elif ev.kind == "escape":
            text, level = f"target {ev.target_id} escaped at t = {ev.t_s:.1f} s", fm.LogLevel.Warning
        elif ev.kind == "start":
            text, level = f"game start at t = {ev.t_s:.1f} s", fm.LogLevel.Info
        else:
            text, level = f"game over at t = {ev.t_s:.1f} s", fm.LogLevel.Info
        return ViewMessage(T_EVENTS, ev.t_s, fm.Log(timestamp=timestamp(ev.t_s), level=level, message=text,
                                                   name=keys.EVENT))

    # ------------------------------------------------------------------ static scene
    def world(self, t_s: float = 0.0) -> list[ViewMessage]:
        """The AOI border and the obstacles (static: publish once, and again for late viewers)."""
        ts = timestamp(t_s)
        L = self.L
        border = _xy_at(np.array([[0, 0], [L, 0], [L, L], [0, L]], float), 0.0)
        ents = [fm.SceneEntity(timestamp=ts, frame_id=FRAME, id="aoi", metadata=_kv(size_m=L),
                               lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=2.0,
                                                       scale_invariant=True, points=_points(border),
                                                       color=_colour(COLOURS["aoi"]))])]
        for j, ob in enumerate(self.scenario.obstacles):
            tri = geo.extrude_polygon(ob.array(), self.obstacle_height_m)
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=FRAME, id=f"obstacle/{j}", metadata=_kv(name=ob.name),
                                       triangles=[fm.TriangleListPrimitive(points=_points(tri),
                                                                           color=_colour(COLOURS["obstacle"]))]))
        return [ViewMessage(T_WORLD, t_s, fm.SceneUpdate(entities=ents))]

    # ------------------------------------------------------------------ one frame
    def frame(self, t_s: float | None = None) -> list[ViewMessage]:
        """Everything dynamic at ``t_s`` (default: the latest message time)."""
        t = self.t_s if t_s is None else float(t_s)
        while self._detections and self._detections[0][0] < t - self.detection_window_s:
            self._detections.popleft()
        self.frames += 1
        ts = timestamp(t)
        clear = [fm.SceneEntityDeletion(timestamp=ts, type=fm.SceneEntityDeletionType.All)]
        out = [
            ViewMessage(T_SENSORS, t, fm.SceneUpdate(deletions=clear, entities=self._sensor_entities(ts))),
            ViewMessage(T_TARGETS, t, fm.SceneUpdate(deletions=clear, entities=self._target_entities(ts))),
            ViewMessage(T_TRACKS, t, fm.SceneUpdate(deletions=clear, entities=self._track_entities(ts))),
            ViewMessage(T_CTARGETS, t, fm.SceneUpdate(deletions=clear, entities=self._c_target_entities(ts))),
            ViewMessage(T_PLANS, t, fm.SceneUpdate(deletions=clear, entities=self._plan_entities(ts))),
            ViewMessage(T_DETECTIONS, t, fm.SceneUpdate(deletions=clear, entities=self._detection_entities(ts))),
            ViewMessage(T_TF, t, self._transforms(ts)),
        ]
        out += self._fixes(t, ts)
        self._sample_p_s(t)
        out.append(ViewMessage(T_METRICS, t, self.metrics(t), metrics_schema()))
        return out

    def _sensor_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        ents = []
        g = self._glyph_m
        for sid in sorted(self.sensors):
            s, st = self._by_id[sid], self.sensors[sid]
            col = sensor_colour(s.platform, st.mode)
            z = st.alt_m if not s.is_ugv else 0.0
            if s.is_ugv and s.polygon is not None:
                poly = np.asarray(s.polygon, float)
                size = (max(float(np.ptp(poly[:, 0])), g), max(float(np.ptp(poly[:, 1])), g), max(0.5 * g, 0.3))
            else:
                size = (g, g, 0.4 * g)
            rim = _xy_at(geo.circle_points(st.x_m, st.y_m, s.fov_radius_m, 32), 0.02)
            lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=1.5, scale_invariant=True,
                                      points=_points(rim), color=_colour(col))]
            if not s.is_ugv:  # a UAV's footprint is on the ground: a plumb line from the vehicle
                lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=1.0,
                                              scale_invariant=True, color=_colour(col, 0.6),
                                              points=_points(np.array([[st.x_m, st.y_m, 0.0], [st.x_m, st.y_m, z]]))))
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"sensor/{sid}",
                metadata=_kv(sensor_id=sid, platform=s.platform, mode=st.mode),
                cubes=[fm.CubePrimitive(pose=_pose(st.x_m, st.y_m, z + 0.5 * size[2], st.heading_rad),
                                        size=fm.Vector3(x=size[0], y=size[1], z=size[2]), color=_colour(col))],
                cylinders=[fm.CylinderPrimitive(pose=_pose(st.x_m, st.y_m, 0.01),
                                                size=fm.Vector3(x=2 * s.fov_radius_m, y=2 * s.fov_radius_m, z=0.02),
                                                bottom_scale=1.0, top_scale=1.0, color=_colour(col, 0.12))],
                lines=lines,
                texts=[_text(st.x_m, st.y_m, z + size[2] + 0.5 * g, f"{s.platform.upper()} {sid} ({st.mode})",
                             col, 12)],
            ))
        return ents

    def _target_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        ents = []
        for tid in sorted(self.targets):
            tt = self.targets[tid]
            state = "captured" if tid in self.captured else ("escaped" if tid in self.escaped else tt.state)
            col = COLOURS["target"] if state == "active" else COLOURS["captured"]
            tri = geo.heading_triangle(tt.x_m, tt.y_m, tt.heading_rad, 1.3 * self._glyph_m, 0.05)
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"target/{tid}",
                metadata=_kv(target_id=tid, state=state, truth="display only"),
                triangles=[fm.TriangleListPrimitive(points=_points(tri),
                                                    color=_colour(col, 1.0 if state == "active" else 0.5))],
                texts=[_text(tt.x_m, tt.y_m, 1.5 * self._glyph_m,
                             f"target {tid}" + ("" if state == "active" else f" ({state})"), col, 11)],
            ))
        return ents

    def _track_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        ents = []
        col = COLOURS["track"]
        z = 0.08
        for tr in sorted(self.tracks, key=lambda tr: tr.track_id):
            cov = np.asarray(tr.cov, float).reshape(4, 4)
            a, b, ang = geo.covariance_ellipse(cov[:2, :2], N_SIGMA)
            ring = _xy_at(geo.ellipse_points(tr.x_m, tr.y_m, max(a, 1e-3), max(b, 1e-3), ang, 32), z)
            lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=1.5, scale_invariant=True,
                                      points=_points(ring), color=_colour(col))]
            hist = self._history.get(tr.track_id, [])[-HISTORY_POINTS:]
            if len(hist) >= 2:
                lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=1.0,
                                              scale_invariant=True, points=_points(_xy_at(np.array(hist), z)),
                                              color=_colour(col, 0.6)))
            arrows = []
            speed = math.hypot(tr.vx_mps, tr.vy_mps)
            if speed > 1e-3:
                length = speed * ARROW_S
                head = min(0.6 * length, self._glyph_m)
                arrows.append(fm.ArrowPrimitive(
                    pose=_pose(tr.x_m, tr.y_m, z, math.atan2(tr.vy_mps, tr.vx_mps)),
                    shaft_length=max(length - head, 1e-3), shaft_diameter=0.15 * self._glyph_m,
                    head_length=head, head_diameter=0.5 * self._glyph_m, color=_colour(col)))
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"track/{tr.track_id}",
                metadata=_kv(track_id=tr.track_id, status=tr.status, n_sensors=tr.n_sensors, pursuer_id=tr.pursuer_id,
                             sigma2_major_m=round(a, 3), sigma2_minor_m=round(b, 3)),
                spheres=[fm.SpherePrimitive(pose=_pose(tr.x_m, tr.y_m, z), color=_colour(col),
                                            size=fm.Vector3(x=0.5 * self._glyph_m, y=0.5 * self._glyph_m,
                                                            z=0.5 * self._glyph_m))],
                lines=lines, arrows=arrows,
                texts=[_text(tr.x_m, tr.y_m, self._glyph_m, f"track {tr.track_id} ({tr.status})", col, 10)],
            ))
        return ents

    def _c_target_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        ents = []
        aoi = shapely.box(0.0, 0.0, self.L, self.L)
        for tr in sorted(self.tracks, key=lambda tr: tr.track_id):
            if tr.status != "partial":
                continue
            view = TrackView(tr.track_id, tr.x_m, tr.y_m, tr.vx_mps, tr.vy_mps, tr.status, tr.pursuer_id,
                             np.empty((0, 2)))
            region = shapely.intersection(c_target_region(self.scenario, view), aoi)
            region = shapely.simplify(region, 0.002 * self.L)
            verts: list[tuple[float, float]] = []
            index: dict[tuple[float, float], int] = {}
            tri_idx: list[int] = []
            rims = []
            for part in shapely.get_parts(region):
                if not isinstance(part, shapely.Polygon) or part.is_empty:
                    continue
                for tri in shapely.get_parts(shapely.constrained_delaunay_triangles(part)):
                    for x, y in np.asarray(tri.exterior.coords)[:3]:
                        key = (float(x), float(y))
                        if key not in index:
                            index[key] = len(verts)
                            verts.append(key)
                        tri_idx.append(index[key])
                rims.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=1.0,
                                             scale_invariant=True, color=_colour(COLOURS["c_target_edge"]),
                                             points=_points(_xy_at(np.asarray(part.exterior.coords)[:-1], 0.03))))
            if not tri_idx:
                continue
            pts = _xy_at(np.array(verts), 0.03)
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"c_target/{tr.track_id}", metadata=_kv(track_id=tr.track_id),
                triangles=[fm.TriangleListPrimitive(points=_points(pts), indices=tri_idx,
                                                    color=_colour(COLOURS["c_target"], 0.35))],
                lines=rims))
        return ents

    def _plan_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        ents = []
        for sid in sorted(self.sensors):
            s, st = self._by_id[sid], self.sensors[sid]
            if len(st.plan) < 2:
                continue
            z = 0.06 if s.is_ugv else st.plan_alt_m
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"plan/{sid}", metadata=_kv(sensor_id=sid, mode=st.mode),
                lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=1.0, scale_invariant=True,
                                        points=_points(_xy_at(st.plan, z)),
                                        color=_colour(sensor_colour(s.platform, st.mode), 0.8))]))
        return ents

    def _detection_entities(self, ts: fm.Timestamp) -> list[fm.SceneEntity]:
        if not self._detections:
            return []
        xy = np.array([(x, y) for _, x, y in self._detections], float)
        tri = geo.diamonds(xy, 0.4 * self._glyph_m, 0.1)
        return [fm.SceneEntity(timestamp=ts, frame_id=FRAME, id="detections", metadata=_kv(count=len(xy)),
                               triangles=[fm.TriangleListPrimitive(points=_points(tri),
                                                                   color=_colour(COLOURS["detection"]))])]

    def _transforms(self, ts: fm.Timestamp) -> fm.FrameTransforms:
        tfs = []
        for sid in sorted(self.sensors):
            st = self.sensors[sid]
            qx, qy, qz, qw = geo.yaw_quaternion(st.heading_rad)
            tfs.append(fm.FrameTransform(timestamp=ts, parent_frame_id=FRAME, child_frame_id=f"sensor_{sid}",
                                         translation=fm.Vector3(x=st.x_m, y=st.y_m, z=st.alt_m),
                                         rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)))
        for tid in sorted(self.targets):
            tt = self.targets[tid]
            qx, qy, qz, qw = geo.yaw_quaternion(tt.heading_rad)
            tfs.append(fm.FrameTransform(timestamp=ts, parent_frame_id=FRAME, child_frame_id=f"target_{tid}",
                                         translation=fm.Vector3(x=tt.x_m, y=tt.y_m, z=0.0),
                                         rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)))
        return fm.FrameTransforms(transforms=tfs)

    def wgs84(self, x_m: float, y_m: float, alt_m: float = 0.0) -> tuple[float, float, float]:
        """AOI -> (latitude deg, longitude deg, altitude m AMSL) through the scenario's origin."""
        to_wgs84: Callable[..., tuple[Any, Any, Any]] = self.geo.aoi_to_wgs84  # the frames module is untyped
        lat, lon, h = to_wgs84(x_m, y_m, alt_m)
        return float(lat), float(lon), float(h)

    def _fix(self, topic: str, t: float, ts: fm.Timestamp, frame_id: str, x: float, y: float, alt: float,
             colour: str, **meta: Any) -> ViewMessage:
        lat, lon, h = self.wgs84(x, y, alt)
        return ViewMessage(topic, t, fm.LocationFix(
            timestamp=ts, frame_id=frame_id, latitude=lat, longitude=lon, altitude=h,
            position_covariance=[0.0] * 9,
            position_covariance_type=fm.LocationFixPositionCovarianceType.Unknown,
            color=_colour(colour), metadata=_kv(**meta)))

    def _fixes(self, t: float, ts: fm.Timestamp) -> list[ViewMessage]:
        out = []
        for sid in sorted(self.sensors):
            s, st = self._by_id[sid], self.sensors[sid]
            out.append(self._fix(map_topic("sensor", sid), t, ts, f"sensor_{sid}", st.x_m, st.y_m, st.alt_m,
                                 sensor_colour(s.platform, st.mode), platform=s.platform, mode=st.mode))
        for tid in sorted(self.targets):
            tt = self.targets[tid]
            state = "captured" if tid in self.captured else ("escaped" if tid in self.escaped else tt.state)
            out.append(self._fix(map_topic("target", tid), t, ts, f"target_{tid}", tt.x_m, tt.y_m, 0.0,
                                 COLOURS["target"] if state == "active" else COLOURS["captured"], state=state))
        return out

    # ------------------------------------------------------------------ series
    def _sample_p_s(self, t: float) -> None:
        """P_S (eq. 19) of the sensors' configuration at every ``P_S_EVERY_S`` (metrics.json's series)."""
        if not self._p_s_on or not self._pose_xy:
            return
        while self._p_s_next <= t + 1e-9:
            if self._p_s_model is None:
                from agents.inputs import free_points_for, track_prior  # noqa: PLC0415 - heavy, only with p_s on

                pts, wts = free_points_for(self.scenario)
                self._p_s_model = (pts, wts, track_prior(self.scenario))
            from agents import coverage  # noqa: PLC0415 - heavy, only with p_s on

            pts, wts, prior = self._p_s_model
            radius = {s.id: s.fov_radius_m for s in self.scenario.sensors}
            X = np.array([[x, y, radius[sid]] for sid, (x, y) in sorted(self._pose_xy.items())])
            p = coverage.detection_probability(X, pts, wts, prior, k=self.scenario.planner.ps_k)
            self.p_s.append((round(self._p_s_next, 6), round(float(p), 9)))
            self._p_s_next += P_S_EVERY_S

    def metrics(self, t: float) -> dict[str, Any]:
        states = {tid: ("captured" if tid in self.captured else "escaped" if tid in self.escaped else tt.state)
                  for tid, tt in self.targets.items()}
        out: dict[str, Any] = {
            "t_s": round(t, 6),
            "targets": len(states),
            "active": sum(1 for s in states.values() if s == "active"),
            "captured": len(self.captured),
            "escaped": len(self.escaped),
            "tracks": len(self.tracks),
            "tracks_full": sum(1 for tr in self.tracks if tr.status == "full"),
            "tracks_partial": sum(1 for tr in self.tracks if tr.status == "partial"),
            "pursuing": sum(1 for st in self.sensors.values() if st.mode == "pursue"),
            "detections": self.n_detections,
            "detections_recent": len(self._detections),
        }
        if self.p_s:
            out["p_s_t_s"], out["p_s"] = self.p_s[-1]
        return out


def convert_record(scenario: Scenario, record: Iterable[Sequence[Any]], *, p_s: bool = True) -> Iterator[ViewMessage]:
    """Every Foxglove message of a whole game record, in game-time order (one frame per tick).

    ``record``: ``(rel_key, Envelope[, log_time_ns])`` items in handling order (what
    :func:`sim.metrics.sorted_record` gives and :func:`sim.record.read_record` reads back).
    """
    view = GameView(scenario, p_s=p_s)
    first = True
    for item in record:
        rel, env = item[0], item[1]
        if first:
            yield from view.world(env.t_s)
            first = False
        yield from view.feed(rel, env)
    yield from view.flush()
