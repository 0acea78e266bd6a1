"""Frames like the paper's Figs. 2-6 and an animated GIF of a whole game, from its record.

Input is the :class:`protocol.scenario.Scenario` and the time-ordered record of the game:
``(rel_key, Envelope)`` pairs (``(rel_key, Envelope, log_time_ns)`` triples from
:func:`sim.record.read_record` work as they are). The record is folded into one
:class:`Snapshot` per tick (:func:`build_snapshots`) from

=========================  ==============================================================
``world/truth``            true targets (state active / captured / escaped) and poses
``sensor/<i>/pose``        sensor poses (where ``world/truth`` has none)
``sensor/<i>/assignment``  mode: detect / pursue / deploy / idle (colour of a UGV)
``sensor/<i>/plan``        waypoints of the current channel (thin dashed line); its mode
                           is used for a sensor that never got an assignment
``sensor/<i>/detection``   detections (yellow diamonds, those of the last few seconds)
``fusion/tracks``          estimated tracks: position, velocity arrow, history line;
                           C-targets of the partially observed ones
``world/event``            start, captures (a captured target is drawn hollow grey),
                           escapes, game over
=========================  ==============================================================

Every other key (clock, acks, observations, commands, link status) is ignored.

Colours follow Section IV of the paper: red squares = UGVs in detection mode, green
squares = UGVs in pursuit mode, purple squares = UAVs, thin circles of the same colour =
their FOVs, blue polygons = targets (triangles pointing along the heading), black
polygons = obstacles, yellow diamonds = detections, light-blue cone-like regions =
C-targets (Def. 10, Prop. 1). Estimated tracks, which the paper plots "only once they
have been estimated from Z", are dark blue: dashed history, open circle at the estimate
and an arrow of 10 s of estimated motion.

Only matplotlib's Agg canvas is used (``matplotlib.figure.Figure`` +
``FigureCanvasAgg``; pyplot and its global state are never touched). Frames are drawn
by blitting: the static background (axes, ticks, AOI, legend) is rendered once, then
each frame restores it and draws only the moving artists. PNG and GIF bytes depend on
nothing but the record (no timestamps, no software tag).
"""

from __future__ import annotations

import bisect
import functools
import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import shapely
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection, PolyCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from PIL import Image
from scipy.spatial import cKDTree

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
    "build_snapshots", "snapshot_at", "key_moments", "c_target_region",
    "FrameRenderer", "render_frames", "render_animation",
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

    by_id = {s.id: s for s in scenario.sensors}
    pose = {s.id: (s.x_m, s.y_m, s.heading_rad) for s in scenario.sensors}
    mode_assign: dict[int, str] = {}
    mode_plan: dict[int, str] = {}
    plans: dict[int, np.ndarray] = {}
    targets: dict[int, TargetView] = {}
    captured: set[int] = set()
    escaped: set[int] = set()
    det: deque[tuple[float, float, float]] = deque()
    n_det = 0
    live: dict[int, Any] = {}          # track_id -> TrackState
    hist: dict[int, _History] = {}
    dead: dict[int, np.ndarray] = {}
    started = game_over = False
    deploy_t: float | None = None

    snaps: list[Snapshot] = []
    k = 0
    for t in times:
        while k < len(items) and items[k][1].t_s <= t + 1e-9:
            rel, env = items[k]
            msg = env.msg
            k += 1
            sid = keys.sensor_id_of(rel)
            if rel == keys.TRUTH and isinstance(msg, Truth):
                for tt in msg.targets:
                    targets[tt.target_id] = TargetView(tt.target_id, tt.x_m, tt.y_m, tt.heading_rad, tt.state)
                    if tt.state == "captured":
                        captured.add(tt.target_id)
                    elif tt.state == "escaped":
                        escaped.add(tt.target_id)
                for ts in msg.sensors:
                    if ts.sensor_id in pose:
                        pose[ts.sensor_id] = (ts.x_m, ts.y_m, ts.heading_rad)
            elif rel == keys.TRACKS and isinstance(msg, Tracks):
                now = {tr.track_id: tr for tr in msg.tracks}
                for tid in live.keys() - now.keys():
                    dead[tid] = hist[tid].view()
                for tid, tr in now.items():
                    hist.setdefault(tid, _History()).append(tr.x_m, tr.y_m)
                    dead.pop(tid, None)
                live = now
            elif rel == keys.EVENT and isinstance(msg, WorldEvent):
                if msg.kind == "capture" and msg.target_id >= 0:
                    captured.add(msg.target_id)
                elif msg.kind == "escape" and msg.target_id >= 0:
                    escaped.add(msg.target_id)
                elif msg.kind == "start":
                    started = True
                elif msg.kind == "game_over":
                    game_over = True
            elif sid is None or sid not in by_id:
                continue
            elif isinstance(msg, Pose) and rel.endswith("/pose"):
                pose[sid] = (msg.x_m, msg.y_m, msg.heading_rad)
            elif isinstance(msg, Assignment) and rel.endswith("/assignment"):
                mode_assign[sid] = msg.mode
                if msg.mode == "deploy":
                    deploy_t = msg.t_s if deploy_t is None else max(deploy_t, msg.t_s)
            elif isinstance(msg, Plan) and rel.endswith("/plan"):
                mode_plan[sid] = msg.mode
                plans[sid] = np.asarray(msg.waypoints, dtype=float).reshape(-1, 2)
            elif isinstance(msg, Detection) and rel.endswith("/detection"):
                for px, py in msg.points:
                    det.append((msg.t_s, px, py))
                n_det += len(msg.points)
        while det and det[0][0] < t - detection_window_s:
            det.popleft()

        sensors = tuple(
            SensorView(s.id, s.platform, *pose[s.id], mode_assign.get(s.id, mode_plan.get(s.id, "idle")),
                       s.fov_radius_m)
            for s in scenario.sensors)
        tviews = []
        for tid in sorted(targets):
            tv = targets[tid]
            state = "captured" if tid in captured else ("escaped" if tid in escaped else tv.state)
            tviews.append(tv if state == tv.state else TargetView(tv.target_id, tv.x_m, tv.y_m, tv.heading_rad, state))
        tracks = tuple(
            TrackView(tr.track_id, tr.x_m, tr.y_m, tr.vx_mps, tr.vy_mps, tr.status, tr.pursuer_id, hist[tid].view())
            for tid, tr in sorted(live.items()))
        det_xy = np.array([(x, y) for _, x, y in det], dtype=float).reshape(-1, 2)
        snaps.append(Snapshot(
            t_s=float(t), sensors=sensors, targets=tuple(tviews), tracks=tracks,
            dead_tracks=tuple(dead[tid] for tid in sorted(dead)), detections_xy=det_xy,
            plans=tuple((sid, plans[sid]) for sid in sorted(plans)),
            n_detections_total=n_det, n_captured=len(captured), n_escaped=len(escaped),
            started=started, game_over=game_over, deploy_t_s=deploy_t,
        ))
    return snaps


def snapshot_at(snapshots: Sequence[Snapshot], t_s: float) -> Snapshot:
    """The last snapshot at or before ``t_s`` (the first one if ``t_s`` precedes them all)."""
    if not snapshots:
        raise RenderError("no snapshots")
    j = bisect.bisect_right([s.t_s for s in snapshots], t_s + 1e-9) - 1
    return snapshots[max(j, 0)]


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


# --------------------------------------------------------------------------- drawing helpers
def _triangles(xy: np.ndarray, heading: np.ndarray, size_m: float) -> np.ndarray:
    """(n, 3, 2) isosceles triangles pointing along ``heading`` (nose at +size)."""
    body = np.array([[1.0, 0.0], [-0.6, 0.55], [-0.6, -0.55]]) * size_m
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x = body[None, :, 0] * c - body[None, :, 1] * s
    y = body[None, :, 0] * s + body[None, :, 1] * c
    out: np.ndarray = np.stack([x, y], axis=-1) + xy[:, None, :]
    return out


def _arrows(xy: np.ndarray, v: np.ndarray, scale_s: float, head_m: float) -> np.ndarray:
    """(n, 7, 2) arrow polygons from ``xy`` along ``v * scale_s`` (head of ``head_m``)."""
    d = v * scale_s
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    u = d / length[:, None]
    nrm = np.column_stack([-u[:, 1], u[:, 0]])
    head = np.minimum(head_m, 0.6 * length)[:, None]
    shaft_w = 0.12 * head_m
    tip = xy + d
    base = tip - u * head
    pts = [xy + nrm * shaft_w, base + nrm * shaft_w, base + nrm * head * 0.55, tip,
           base - nrm * head * 0.55, base - nrm * shaft_w, xy - nrm * shaft_w]
    return np.stack(pts, axis=1)


@functools.lru_cache(maxsize=1)
def _palette() -> tuple[bytes, np.ndarray]:
    """A fixed 256-colour palette (paper colours, their blends with white and light blue,
    a grey ramp) and a 32^3 RGB -> index lookup table for fast, deterministic GIF frames."""
    base = [np.array(to_rgb(c)) for c in COLOURS.values()]
    white = np.ones(3)
    ctgt = np.array(to_rgb(COLOURS["c_target"]))
    ctgt_bg = 0.55 * white + 0.45 * ctgt  # C-target fill (alpha ~0.45) over white
    cols = [np.full(3, g) for g in np.linspace(0, 1, 24)]
    for c in base:
        cols += [a * c + (1 - a) * white for a in (1.0, 0.8, 0.6, 0.4, 0.25, 0.12)]
        cols += [a * c + (1 - a) * ctgt_bg for a in (0.75, 0.5, 0.25)]
        cols += [a * c for a in (0.6, 0.3)]
    pal = np.unique(np.round(np.array(cols) * 255).astype(np.int64), axis=0)[:256]
    q = (np.arange(32) * 8 + 4).astype(np.int64)
    cube = np.stack(np.meshgrid(q, q, q, indexing="ij"), axis=-1).reshape(-1, 3)
    _, nearest = cKDTree(pal.astype(float)).query(cube.astype(float))
    lut = nearest.astype(np.uint8).reshape(32, 32, 32)
    flat = np.zeros((256, 3), dtype=np.uint8)
    flat[: len(pal)] = pal
    return flat.tobytes(), lut


class FrameRenderer:
    """One reusable figure that draws :class:`Snapshot` s (blitting the static background).

    Parameters
    ----------
    scenario : Scenario
    dpi : int
        Pixels per inch; the figure is ``size_in`` x ``size_in`` inches.
    size_in : float
    """

    def __init__(self, scenario: Scenario, dpi: int = 100, size_in: float = 7.0) -> None:
        self.scenario = scenario
        self.dpi = int(dpi)
        L = scenario.aoi.size_m
        self._L = L
        self._c_target_fn = _c_target_fn() or _sector_fallback
        self._aoi = shapely.box(0.0, 0.0, L, L)  # C-targets are sets of sensor positions in S
        self.fig = Figure(figsize=(size_in, size_in), dpi=self.dpi, facecolor=COLOURS["background"])
        self.canvas: Any = cast(Any, FigureCanvasAgg(self.fig))  # matplotlib's canvas methods are untyped
        ax = self.ax = self.fig.add_axes((0.09, 0.19, 0.88, 0.72))
        pad = 0.02 * L
        ax.set_xlim(-pad, L + pad)
        ax.set_ylim(-pad, L + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m, east)", fontsize=9)
        ax.set_ylabel("y (m, north)", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.add_patch(Rectangle((0, 0), L, L, fill=False, edgecolor=COLOURS["aoi"], linewidth=1.2, zorder=1))

        ugv = np.array([s.is_ugv for s in scenario.sensors])
        self._ugv_mask = ugv
        radii = np.array([s.fov_radius_m for s in scenario.sensors])
        self._tri_m = 0.02 * L
        dyn: list[Any] = []

        def add(artist: Any) -> Any:
            artist.set_animated(True)
            dyn.append(artist)
            return artist

        self._ctgt = add(ax.add_collection(PolyCollection(
            [], facecolors=COLOURS["c_target"], edgecolors=COLOURS["c_target_edge"], alpha=0.45,
            linewidths=0.6, zorder=2)))
        self._obst = add(ax.add_collection(PolyCollection(
            [o.array() for o in scenario.obstacles], facecolors=COLOURS["obstacle"],
            edgecolors=COLOURS["obstacle"], zorder=3)))
        self._dead = add(ax.add_collection(LineCollection(
            [], colors=COLOURS["track"], linewidths=0.8, linestyles=(0, (1, 2)), alpha=0.45, zorder=4)))
        self._plan = add(ax.add_collection(LineCollection([], linewidths=0.8, linestyles=(0, (4, 3)), alpha=0.8,
                                                          zorder=4)))
        self._fov = add(ax.add_collection(EllipseCollection(
            widths=2 * radii, heights=2 * radii, angles=np.zeros(len(radii)), units="xy",
            offsets=np.zeros((len(radii), 2)), offset_transform=ax.transData,
            facecolors="none", edgecolors="k", linewidths=0.8, zorder=5)))
        self._hist = add(ax.add_collection(LineCollection(
            [], colors=COLOURS["track"], linewidths=1.2, linestyles=(0, (5, 2.5)), zorder=6)))
        self._tgt = add(ax.add_collection(PolyCollection([], linewidths=1.0, zorder=7)))
        self._arrow = add(ax.add_collection(PolyCollection(
            [], facecolors=COLOURS["track"], edgecolors=COLOURS["track"], linewidths=0.3, zorder=8)))
        self._est = add(ax.scatter([], [], marker="o", s=70, facecolors="none", edgecolors=COLOURS["track"],
                                   linewidths=1.1, zorder=8))
        self._det = add(ax.scatter([], [], marker="D", s=18, c=COLOURS["detection"],
                                   edgecolors=COLOURS["detection_edge"], linewidths=0.5, zorder=6.5))
        self._ugv = add(ax.scatter(np.zeros(ugv.sum()), np.zeros(ugv.sum()), marker="s", s=70,
                                   edgecolors="k", linewidths=0.6, zorder=10))
        self._uav = add(ax.scatter(np.zeros((~ugv).sum()), np.zeros((~ugv).sum()), marker="s", s=70,
                                   c=COLOURS["uav"], edgecolors="k", linewidths=0.6, zorder=10))
        self._title = add(self.fig.text(0.5, 0.978, "", ha="center", va="top", fontsize=11))
        self._status = add(self.fig.text(0.5, 0.945, "", ha="center", va="top", fontsize=9, color="#333333"))
        self._dyn = dyn

        handles = [
            Line2D([], [], ls="", marker="s", ms=8, mfc=COLOURS["ugv_detect"], mec="k", label="UGV, detection mode"),
            Line2D([], [], ls="", marker="s", ms=8, mfc=COLOURS["ugv_pursue"], mec="k", label="UGV, pursuit mode"),
            Line2D([], [], ls="", marker="s", ms=8, mfc=COLOURS["uav"], mec="k", label="UAV (detection only)"),
            Line2D([], [], ls="", marker="o", ms=11, mfc="none", mec="#555555", label="FOV (sensor colour)"),
            Line2D([], [], ls="", marker="^", ms=8, mfc=COLOURS["target"], mec=COLOURS["target"],
                   label="target (truth)"),
            Line2D([], [], ls="", marker="^", ms=8, mfc="none", mec=COLOURS["captured"], label="captured / escaped"),
            Line2D([], [], ls=(0, (5, 2.5)), marker="o", mfc="none", color=COLOURS["track"], label="estimated track"),
            Line2D([], [], ls="", marker="D", ms=6, mfc=COLOURS["detection"], mec=COLOURS["detection_edge"],
                   label="detection (recent)"),
            Patch(facecolor=COLOURS["c_target"], edgecolor=COLOURS["c_target_edge"], alpha=0.6, label="C-target"),
            Patch(facecolor=COLOURS["obstacle"], label="obstacle"),
            Line2D([], [], ls=(0, (4, 3)), color="#555555", lw=0.8, label="planned channel"),
        ]
        self.fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False,
                        bbox_to_anchor=(0.5, 0.005), handlelength=2.2, columnspacing=1.2)
        self.canvas.draw()
        self._bg = self.canvas.copy_from_bbox(self.fig.bbox)

    # -- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of a frame in pixels."""
        w, h = self.canvas.get_width_height()
        return h, w

    def data_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) AOI points -> (n, 2) integer (row, col) pixel indices of a frame."""
        disp = self.ax.transData.transform(np.asarray(xy, dtype=float).reshape(-1, 2))
        h, _ = self.shape
        return np.column_stack([np.floor(h - disp[:, 1]), np.floor(disp[:, 0])]).astype(int)

    # -- drawing
    def _update(self, snap: Snapshot, title: str) -> None:
        sens = snap.sensors
        xy = np.array([(s.x_m, s.y_m) for s in sens], dtype=float).reshape(-1, 2)
        mode_col = {sv.sensor_id: (COLOURS["ugv_pursue"] if sv.mode == "pursue" else COLOURS["ugv_detect"])
                    if sv.platform == "ugv" else COLOURS["uav"] for sv in sens}
        cols = [mode_col[s.sensor_id] for s in sens]
        self._fov.set_offsets(xy)
        self._fov.set_edgecolor(cols)
        ugv = np.array([s.platform == "ugv" for s in sens], dtype=bool)
        self._ugv.set_offsets(xy[ugv])
        self._ugv.set_facecolor([c for c, u in zip(cols, ugv, strict=True) if u])
        self._uav.set_offsets(xy[~ugv])

        plans = [(sid, w) for sid, w in snap.plans if len(w) >= 2]
        self._plan.set_segments([w for _, w in plans])
        self._plan.set_color([mode_col.get(sid, "#555555") for sid, _ in plans])

        tg = snap.targets
        if tg:
            txy = np.array([(t.x_m, t.y_m) for t in tg])
            hd = np.array([t.heading_rad for t in tg])
            active = np.array([t.state == "active" for t in tg])
            self._tgt.set_verts(list(_triangles(txy, hd, self._tri_m)))
            self._tgt.set_facecolor([COLOURS["target"] if a else "none" for a in active])
            self._tgt.set_edgecolor([COLOURS["target"] if a else COLOURS["captured"] for a in active])
        else:
            self._tgt.set_verts([])

        tr = snap.tracks
        self._hist.set_segments([t.history_xy for t in tr if len(t.history_xy) >= 2])
        self._dead.set_segments([h for h in snap.dead_tracks if len(h) >= 2])
        if tr:
            exy = np.array([(t.x_m, t.y_m) for t in tr])
            v = np.array([(t.vx_mps, t.vy_mps) for t in tr])
            self._est.set_offsets(exy)
            moving = np.hypot(v[:, 0], v[:, 1]) > 1e-3
            self._arrow.set_verts(list(_arrows(exy[moving], v[moving], _ARROW_S, 0.02 * self._L)))
        else:
            self._est.set_offsets(np.empty((0, 2)))
            self._arrow.set_verts([])
        polys = []
        for t in tr:
            if t.status != "partial":
                continue
            region = shapely.intersection(c_target_region(self.scenario, t, self._c_target_fn), self._aoi)
            for part in shapely.get_parts(region):
                if isinstance(part, shapely.Polygon) and not part.is_empty:
                    polys.append(np.asarray(part.exterior.coords))
        self._ctgt.set_verts(polys)
        self._det.set_offsets(snap.detections_xy if len(snap.detections_xy) else np.empty((0, 2)))

        self._title.set_text(title)
        n_t = len(snap.targets)
        self._status.set_text(
            f"t = {snap.t_s:.1f} s   captured {snap.n_captured}/{n_t}   escaped {snap.n_escaped}   "
            f"in pursuit {snap.n_pursuing}   tracks {len(tr)}   detections {snap.n_detections_total}")

    def draw(self, snap: Snapshot, title: str = "") -> np.ndarray:
        """Render one snapshot; returns the frame as an (H, W, 3) uint8 array (a copy)."""
        self.canvas.restore_region(self._bg)
        self._update(snap, title)
        renderer = self.canvas.get_renderer()
        for artist in sorted(self._dyn, key=lambda a: a.get_zorder()):
            artist.draw(renderer)
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def save_png(self, snap: Snapshot, path: str | Path, title: str = "") -> Path:
        """Render ``snap`` to a PNG (no timestamp or software tag: same snapshot, same bytes)."""
        path = Path(path)
        Image.fromarray(self.draw(snap, title)).save(path, format="PNG", dpi=(self.dpi, self.dpi))
        return path

    def to_palette(self, rgb: np.ndarray) -> Image.Image:
        """Map a frame to the fixed GIF palette (nearest colour, no dithering)."""
        palette_bytes, lut = _palette()
        c = rgb.astype(np.uint16) >> 3
        idx = lut.ravel()[(c[..., 0] << 10) | (c[..., 1] << 5) | c[..., 2]]
        im = Image.frombytes("P", (rgb.shape[1], rgb.shape[0]), idx.tobytes())
        im.putpalette(palette_bytes)
        return im


# --------------------------------------------------------------------------- entry points
def _title(scenario: Scenario, stem: str, t_s: float, found: bool) -> str:
    text = f"{FIGURES[stem]} = {t_s:.1f} s"
    if not found:
        text += {"fig2_t0": " (no deployment seen)", "fig3_t1": " (fewer than 3 detections: shown at tf)",
                 "fig4_t2": " (no capture: shown at tf)", "fig5_t3": " (no pursuit: shown at tf)"}.get(stem, "")
    return f"{scenario.name}: {text}"


def render_frames(scenario: Scenario, record: Iterable[Sequence[Any]], out_dir: str | Path,
                  dpi: int = 100, detection_window_s: float = 5.0) -> list[Path]:
    """Write ``fig2_t0.png`` ... ``fig6_tf.png`` (the moments of :func:`key_moments`).

    Returns the paths in figure order. Same record -> same bytes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    snaps = build_snapshots(scenario, record, detection_window_s)
    moments = _moments(snaps)
    fr = FrameRenderer(scenario, dpi=dpi)
    paths = []
    for stem, (t, found) in moments.items():
        paths.append(fr.save_png(snapshot_at(snaps, t), out / f"{stem}.png", _title(scenario, stem, t, found)))
    return paths


def render_animation(scenario: Scenario, record: Iterable[Sequence[Any]], path: str | Path,
                     every_s: float = 2.0, fps: float = 10, max_frames: int = 400, dpi: int = 72,
                     detection_window_s: float = 5.0) -> Path:
    """Write an animated GIF of the whole game: one frame every ``every_s`` of game time.

    If that gives more than ``max_frames`` frames the step grows to fit. Frames are drawn
    by one reused :class:`FrameRenderer` and mapped to a fixed palette; the last frame is
    held for 2 s. Same record -> same bytes.
    """
    if not every_s > 0 or not fps > 0 or max_frames < 1:
        raise RenderError(f"every_s, fps > 0 and max_frames >= 1 expected, got {every_s}, {fps}, {max_frames}")
    snaps = build_snapshots(scenario, record, detection_window_s)
    t_a, t_b = snaps[0].t_s, key_moments(snaps)["fig6_tf"]
    step = max(every_s, (t_b - t_a) / max(max_frames - 1, 1))
    n = min(max_frames, int(math.floor((t_b - t_a) / step + 1e-9)) + 1)
    times = [t_a + j * step for j in range(n)]
    if times[-1] < t_b - 1e-9 and len(times) < max_frames:
        times.append(t_b)
    elif times[-1] < t_b - 1e-9:
        times[-1] = t_b
    fr = FrameRenderer(scenario, dpi=dpi)
    frames = [fr.to_palette(fr.draw(snapshot_at(snaps, t), f"{scenario.name}: game replay")) for t in times]
    frame_ms = max(int(round(1000.0 / fps)), 20)
    durations = [frame_ms] * (len(frames) - 1) + [max(2000, frame_ms)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=durations,
                   loop=0, optimize=False, disposal=1)
    return path
