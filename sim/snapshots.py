"""The game as the frames and the Foxglove view see it: one :class:`Snapshot` per tick.

Folded from the time-ordered record (``(rel_key, Envelope)`` pairs, or the triples of
:func:`sim.record.read_record`) by :func:`build_snapshots`; see :mod:`sim.render` for what
each key contributes and the colour code. This part needs no matplotlib, so the record
writer and the Foxglove view (``viz.convert``) use it without loading a plotting library;
:mod:`sim.render` draws the snapshots and re-exports these names.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from protocol import keys
from protocol.messages import (
    Assignment,
    Detection,
    Envelope,
    Plan,
    Pose,
    Tracks,
    Truth,
    WorldEvent,
)
from protocol.scenario import Scenario
from sim.errors import RenderError

__all__ = [
    "COLOURS", "FIGURES", "RenderError",
    "SensorView", "TargetView", "TrackView", "Snapshot",
    "build_snapshots", "iter_snapshots", "snapshot_at", "key_moments", "c_target_region",
]


#: The paper's colour code (Section IV), as RGB hex strings.
COLOURS: dict[str, str] = {
    "ugv_detect": "#e8141c",    # red squares: UGVs in detection mode
    "ugv_pursue": "#12a012",    # green squares: UGVs in pursuit mode
    "uav": "#8a2be2",           # purple squares: UAVs
    "target": "#1f3cff",        # blue polygons: targets
    "captured": "#8c8c8c",      # hollow grey: captured / escaped targets
    "track": "#0b1f66",         # dark blue: estimated tracks
    "detection": "#ffd500",     # yellow diamonds
    "detection_edge": "#8a6d00",
    "c_target": "#8fd0ff",      # light-blue cone-like regions
    "c_target_edge": "#4aa8e8",
    "obstacle": "#000000",      # black polygons
    "aoi": "#404040",
    "background": "#ffffff",
}

#: Figure file stem -> what the paper's figure shows (used in titles).
FIGURES: dict[str, str] = {
    "fig2_t0": "Fig. 2: initial time t0",
    "fig3_t1": "Fig. 3: first three detections, t1",
    "fig4_t2": "Fig. 4: first capture, t2",
    "fig5_t3": "Fig. 5: sensors in pursuit, t3",
    "fig6_tf": "Fig. 6: final time tf",
}

_ARROW_S = 10.0  # the velocity arrow shows this many seconds of estimated motion


# --------------------------------------------------------------------------- snapshots
@dataclass(frozen=True)
class SensorView:
    sensor_id: int
    platform: str          # 'ugv' | 'uav'
    x_m: float
    y_m: float
    heading_rad: float
    mode: str              # 'detect' | 'pursue' | 'deploy' | 'idle'
    fov_radius_m: float


@dataclass(frozen=True)
class TargetView:
    target_id: int
    x_m: float
    y_m: float
    heading_rad: float
    state: str             # 'active' | 'captured' | 'escaped'


@dataclass(frozen=True)
class TrackView:
    track_id: int
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    status: str            # 'partial' | 'full'
    pursuer_id: int
    history_xy: np.ndarray = field(repr=False)  # (n, 2) estimated positions so far (read-only)


@dataclass(frozen=True)
class Snapshot:
    """The game as the renderer sees it at ``t_s`` (everything stamped up to ``t_s``)."""

    t_s: float
    sensors: tuple[SensorView, ...]
    targets: tuple[TargetView, ...]
    tracks: tuple[TrackView, ...]                  # live tracks (latest fusion/tracks)
    dead_tracks: tuple[np.ndarray, ...] = field(repr=False)  # histories of deleted tracks
    detections_xy: np.ndarray = field(repr=False)  # (k, 2) detections of the last window
    plans: tuple[tuple[int, np.ndarray], ...] = field(repr=False)  # (sensor_id, (w, 2))
    n_detections_total: int                        # detection points received so far
    n_captured: int
    n_escaped: int
    started: bool                                  # a 'start' event was seen
    game_over: bool
    deploy_t_s: float | None                       # latest 'deploy' assignment so far

    @property
    def n_pursuing(self) -> int:
        return sum(1 for s in self.sensors if s.mode == "pursue")


class _History:
    """Growing (n, 2) buffer whose prefixes stay valid views (never written again)."""

    __slots__ = ("buf", "n")

    def __init__(self) -> None:
        self.buf = np.empty((16, 2))
        self.n = 0

    def append(self, x: float, y: float) -> None:
        if self.n == len(self.buf):
            self.buf = np.concatenate([self.buf, np.empty_like(self.buf)])
        self.buf[self.n] = (x, y)
        self.n += 1

    def view(self) -> np.ndarray:
        v = self.buf[: self.n]
        v.flags.writeable = False
        return v


def _pairs(record: Iterable[Sequence[Any]]) -> list[tuple[str, Envelope]]:
    out = []
    for item in record:
        rel, env = item[0], item[1]
        if not isinstance(env, Envelope):
            raise RenderError(f"record item for {rel!r}: expected an Envelope, got {type(env).__name__}")
        out.append((rel, env))
    return out


def build_snapshots(scenario: Scenario, record: Iterable[Sequence[Any]],
                    detection_window_s: float = 5.0) -> list[Snapshot]:
    """Fold a game record into one :class:`Snapshot` per tick.

    Snapshot times are the distinct ``t_s`` of the ``world/truth`` messages (of all
    messages if the record has no truth). Messages are applied in order of ``t_s``
    (stable: file order among equal stamps), so that a snapshot at ``t`` holds
    everything stamped up to ``t`` whatever order the transport delivered it in.

    Parameters
    ----------
    scenario : Scenario
    record : iterable of (rel_key, Envelope[, log_time_ns])
    detection_window_s : float
        Detections younger than this are kept in ``Snapshot.detections_xy``.
    """
    items = _pairs(record)
    if not items:
        raise RenderError("the record is empty: nothing to render")
    items.sort(key=lambda kv: kv[1].t_s)  # stable
    truth_t = sorted({env.t_s for rel, env in items if rel == keys.TRUTH and isinstance(env.msg, Truth)})
    times = truth_t or sorted({env.t_s for _, env in items})
    last_t = items[-1][1].t_s
    if last_t > times[-1]:
        times.append(last_t)
    fold = _Fold(scenario, detection_window_s)
    snaps: list[Snapshot] = []
    k = 0
    for t in times:
        while k < len(items) and items[k][1].t_s <= t + 1e-9:
            fold.apply(*items[k])
            k += 1
        snaps.append(fold.snapshot(t))
    return snaps


def iter_snapshots(scenario: Scenario, record: Iterable[Sequence[Any]],
                   detection_window_s: float = 5.0) -> Iterator[Snapshot]:
    """:func:`build_snapshots` one snapshot at a time, for a record already in order of ``t_s`` (a stream).

    The same snapshots for a record that holds ``world/truth`` (every game of sim's), with
    memory for one snapshot's state instead of the whole record: a snapshot is yielded as
    soon as the stream moves past its truth time. Raises :class:`RenderError` on a record out
    of order of ``t_s``, an empty one, or one without truth (use :func:`build_snapshots`).
    """
    fold = _Fold(scenario, detection_window_s)
    pending: float | None = None      # a truth time whose snapshot is not out yet
    last_t: float | None = None
    emitted: float | None = None
    for item in record:
        rel, env = item[0], item[1]
        if not isinstance(env, Envelope):
            raise RenderError(f"record item for {rel!r}: expected an Envelope, got {type(env).__name__}")
        t = env.t_s
        if last_t is not None and t < last_t:
            raise RenderError(f"iter_snapshots: {rel} at {t} s after {last_t} s: the record is not in order of t_s")
        if pending is not None and t > pending + 1e-9:
            yield fold.snapshot(pending)
            emitted, pending = pending, None
        fold.apply(rel, env)
        last_t = t
        if rel == keys.TRUTH and isinstance(env.msg, Truth) and pending is None:
            pending = t
    if last_t is None:
        raise RenderError("the record is empty: nothing to render")
    if pending is not None:
        yield fold.snapshot(pending)
        emitted = pending
    if emitted is None:
        raise RenderError("iter_snapshots: the record holds no world/truth (use build_snapshots)")
    if last_t > emitted:
        yield fold.snapshot(last_t)


class _Fold:
    """The renderer's state of the game, one message at a time (see :mod:`sim.render` for the keys)."""

    def __init__(self, scenario: Scenario, detection_window_s: float) -> None:
        self.scenario = scenario
        self.window_s = detection_window_s
        self.by_id = {s.id: s for s in scenario.sensors}
        self.pose = {s.id: (s.x_m, s.y_m, s.heading_rad) for s in scenario.sensors}
        self.mode_assign: dict[int, str] = {}
        self.mode_plan: dict[int, str] = {}
        self.plans: dict[int, np.ndarray] = {}
        self.targets: dict[int, TargetView] = {}
        self.captured: set[int] = set()
        self.escaped: set[int] = set()
        self.det: deque[tuple[float, float, float]] = deque()
        self.n_det = 0
        self.live: dict[int, Any] = {}          # track_id -> TrackState
        self.hist: dict[int, _History] = {}
        self.dead: dict[int, np.ndarray] = {}
        self.started = self.game_over = False
        self.deploy_t: float | None = None

    def apply(self, rel: str, env: Envelope) -> None:
        msg = env.msg
        sid = keys.sensor_id_of(rel)
        if rel == keys.TRUTH and isinstance(msg, Truth):
            for tt in msg.targets:
                self.targets[tt.target_id] = TargetView(tt.target_id, tt.x_m, tt.y_m, tt.heading_rad, tt.state)
                if tt.state == "captured":
                    self.captured.add(tt.target_id)
                elif tt.state == "escaped":
                    self.escaped.add(tt.target_id)
            for ts in msg.sensors:
                if ts.sensor_id in self.pose:
                    self.pose[ts.sensor_id] = (ts.x_m, ts.y_m, ts.heading_rad)
        elif rel == keys.TRACKS and isinstance(msg, Tracks):
            now = {tr.track_id: tr for tr in msg.tracks}
            for tid in self.live.keys() - now.keys():
                self.dead[tid] = self.hist[tid].view()
            for tid, tr in now.items():
                self.hist.setdefault(tid, _History()).append(tr.x_m, tr.y_m)
                self.dead.pop(tid, None)
            self.live = now
        elif rel == keys.EVENT and isinstance(msg, WorldEvent):
            if msg.kind == "capture" and msg.target_id >= 0:
                self.captured.add(msg.target_id)
            elif msg.kind == "escape" and msg.target_id >= 0:
                self.escaped.add(msg.target_id)
            elif msg.kind == "start":
                self.started = True
            elif msg.kind == "game_over":
                self.game_over = True
        elif sid is None or sid not in self.by_id:
            return
        elif isinstance(msg, Pose) and rel.endswith("/pose"):
            self.pose[sid] = (msg.x_m, msg.y_m, msg.heading_rad)
        elif isinstance(msg, Assignment) and rel.endswith("/assignment"):
            self.mode_assign[sid] = msg.mode
            if msg.mode == "deploy":
                self.deploy_t = msg.t_s if self.deploy_t is None else max(self.deploy_t, msg.t_s)
        elif isinstance(msg, Plan) and rel.endswith("/plan"):
            self.mode_plan[sid] = msg.mode
            self.plans[sid] = np.asarray(msg.waypoints, dtype=float).reshape(-1, 2)
        elif isinstance(msg, Detection) and rel.endswith("/detection"):
            for px, py in msg.points:
                self.det.append((msg.t_s, px, py))
            self.n_det += len(msg.points)

    def snapshot(self, t: float) -> Snapshot:
        det = self.det
        while det and det[0][0] < t - self.window_s:
            det.popleft()
        pose, targets, captured, escaped = self.pose, self.targets, self.captured, self.escaped
        sensors = tuple(
            SensorView(s.id, s.platform, *pose[s.id], self.mode_assign.get(s.id, self.mode_plan.get(s.id, "idle")),
                       s.fov_radius_m)
            for s in self.scenario.sensors)
        tviews = []
        for tid in sorted(targets):
            tv = targets[tid]
            state = "captured" if tid in captured else ("escaped" if tid in escaped else tv.state)
            tviews.append(tv if state == tv.state else TargetView(tv.target_id, tv.x_m, tv.y_m, tv.heading_rad, state))
        tracks = tuple(
            TrackView(tr.track_id, tr.x_m, tr.y_m, tr.vx_mps, tr.vy_mps, tr.status, tr.pursuer_id,
                      self.hist[tid].view())
            for tid, tr in sorted(self.live.items()))
        det_xy = np.array([(x, y) for _, x, y in det], dtype=float).reshape(-1, 2)
        return Snapshot(
            t_s=float(t), sensors=sensors, targets=tuple(tviews), tracks=tracks,
            dead_tracks=tuple(self.dead[tid] for tid in sorted(self.dead)), detections_xy=det_xy,
            plans=tuple((sid, self.plans[sid]) for sid in sorted(self.plans)),
            n_detections_total=self.n_det, n_captured=len(captured), n_escaped=len(escaped),
            started=self.started, game_over=self.game_over, deploy_t_s=self.deploy_t,
        )


def snapshot_index(times: Sequence[float], t_s: float) -> int:
    """Index of the last of the increasing ``times`` at or before ``t_s`` (0 if ``t_s`` precedes them all)."""
    return max(bisect.bisect_right(times, t_s + 1e-9) - 1, 0)


def snapshot_at(snapshots: Sequence[Snapshot], t_s: float) -> Snapshot:
    """The last snapshot at or before ``t_s`` (the first one if ``t_s`` precedes them all)."""
    if not snapshots:
        raise RenderError("no snapshots")
    return snapshots[snapshot_index([s.t_s for s in snapshots], t_s)]


# --------------------------------------------------------------------------- key moments
def _moments(snapshots: Sequence[Snapshot]) -> dict[str, tuple[float, bool]]:
    """Key moments and whether each one actually happened (else it falls back to tf)."""
    if not snapshots:
        raise RenderError("no snapshots")

    def first(pred: Callable[[Snapshot], bool], after: float = -math.inf) -> float | None:
        for s in snapshots:
            if s.t_s >= after and pred(s):
                return s.t_s
        return None

    over = first(lambda s: s.game_over)
    tf = over if over is not None else snapshots[-1].t_s
    t_dep = snapshots[-1].deploy_t_s
    if t_dep is not None:
        t0 = first(lambda s: s.t_s > t_dep + 1e-9)
    else:
        t0 = first(lambda s: s.started)
    t0_found = t0 is not None
    t0 = t0 if t0 is not None else snapshots[0].t_s
    t1 = first(lambda s: s.n_detections_total >= 3, after=t0)
    t2 = first(lambda s: s.n_captured >= 1)
    t3 = first(lambda s: s.n_pursuing >= 2)
    if t3 is None:
        t3 = first(lambda s: s.n_pursuing >= 1)
    return {
        "fig2_t0": (t0, t0_found),
        "fig3_t1": (t1 if t1 is not None else tf, t1 is not None),
        "fig4_t2": (t2 if t2 is not None else tf, t2 is not None),
        "fig5_t3": (t3 if t3 is not None else tf, t3 is not None),
        "fig6_tf": (tf, True),
    }


def key_moments(snapshots: Sequence[Snapshot]) -> dict[str, float]:
    """The moments of the paper's Figs. 2-6, in seconds of game time.

    * ``fig2_t0``: the initial time after deployment: the first snapshot strictly after
      the latest ``deploy`` assignment (sim applies X0*, eq. 22, at the next step); with
      no deploy assignment in the record, the first snapshot after the ``start`` event;
      else the first snapshot.
    * ``fig3_t1``: the first time (not before t0) at which at least 3 detections have
      been received in total (detection points of all sensors, clutter included: the
      paper's "three detections").
    * ``fig4_t2``: the first capture (``world/event`` capture or a captured truth target).
    * ``fig5_t3``: the first time two sensors are in pursuit mode at once; if that never
      happens, the first time one is.
    * ``fig6_tf``: the game-over event, else the last snapshot.

    A moment that never happens (no capture, no pursuit, fewer than 3 detections) falls
    back to ``fig6_tf``; the frame's title then says so.
    """
    return {k: v for k, (v, _) in _moments(snapshots).items()}


# --------------------------------------------------------------------------- C-targets
def _sector_fallback(position_xy: Any, velocity_xy: Any, horizon_s: float, fov_radius_m: float,
                     heading_half_width_rad: float, speed_max_mps: float) -> shapely.Geometry:
    """Prop. 1: a bounded 2-D cone (sector) grown by the FOV radius (Minkowski sum).

    Same keywords as ``agents.decomposition.c_target`` (used when that is missing).
    """
    p = np.asarray(position_xy, dtype=float).reshape(2)
    v = np.asarray(velocity_xy, dtype=float).reshape(2)
    reach = speed_max_mps * horizon_s
    if float(np.hypot(*v)) < 1e-3 or heading_half_width_rad >= math.pi:
        cone = shapely.buffer(shapely.points(p), reach, quad_segs=8)
    else:
        head = math.atan2(v[1], v[0])
        m = max(4, int(math.ceil(48 * heading_half_width_rad / math.pi)) + 1)
        ang = head + np.linspace(-heading_half_width_rad, heading_half_width_rad, m)
        cone = shapely.polygons(np.vstack([p, p + reach * np.column_stack([np.cos(ang), np.sin(ang)])]))
    return shapely.buffer(cone, fov_radius_m, quad_segs=8)


def _c_target_fn() -> Any:
    try:  # agents.decomposition is another engineer's module: use it when it is there
        from agents import decomposition  # noqa: PLC0415 - optional: the fallback is drawn without it
    except ImportError:
        return None
    return getattr(decomposition, "c_target", None)


def _ugv_fov_m(scenario: Scenario) -> float:
    radii = [s.fov_radius_m for s in scenario.ugvs] or [s.fov_radius_m for s in scenario.sensors]
    return float(max(radii))


def c_target_region(scenario: Scenario, track: TrackView, fn: Any = None) -> shapely.Geometry:
    """The C-target of a partially observed track, for display (Def. 10, Prop. 1).

    A circular sector with apex at the estimate, axis along the estimated velocity,
    half-angle ``planner.c_target_half_width_rad`` and radius
    ``targets.v_max_mps * planner.c_target_horizon_s``, grown by the UGV FOV radius.
    Uses :func:`agents.decomposition.c_target` when it exists (``fn`` overrides).
    """
    fn = fn if fn is not None else (_c_target_fn() or _sector_fallback)
    return fn(np.array([track.x_m, track.y_m]), np.array([track.vx_mps, track.vy_mps]),
              horizon_s=scenario.planner.c_target_horizon_s, fov_radius_m=_ugv_fov_m(scenario),
              heading_half_width_rad=scenario.planner.c_target_half_width_rad,
              speed_max_mps=scenario.targets.v_max_mps)
