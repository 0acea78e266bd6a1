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

import functools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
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

from protocol.scenario import Scenario
from sim.snapshots import (
    _ARROW_S,
    COLOURS,
    FIGURES,
    RenderError,
    SensorView,
    Snapshot,
    TargetView,
    TrackView,
    _c_target_fn,
    _moments,
    _sector_fallback,
    build_snapshots,
    c_target_region,
    iter_snapshots,
    key_moments,
    snapshot_at,
    snapshot_index,
)

__all__ = [
    "COLOURS", "FIGURES", "RenderError",
    "SensorView", "TargetView", "TrackView", "Snapshot",
    "build_snapshots", "snapshot_at", "key_moments", "c_target_region",
    "FrameRenderer", "render_frames", "render_animation", "render_stream", "iter_snapshots",
]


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
    snaps = build_snapshots(scenario, record, detection_window_s)
    return _write_frames(scenario, _moments(snaps), lambda t: snapshot_at(snaps, t), out_dir, dpi)


def _write_frames(scenario: Scenario, moments: dict[str, tuple[float, bool]], at: Callable[[float], Snapshot],
                  out_dir: str | Path, dpi: int) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fr = FrameRenderer(scenario, dpi=dpi)
    paths = []
    for stem, (t, found) in moments.items():
        paths.append(fr.save_png(at(t), out / f"{stem}.png", _title(scenario, stem, t, found)))
    return paths


def _animation_times(t_a: float, t_b: float, every_s: float, fps: float, max_frames: int) -> list[float]:
    if not every_s > 0 or not fps > 0 or max_frames < 1:
        raise RenderError(f"every_s, fps > 0 and max_frames >= 1 expected, got {every_s}, {fps}, {max_frames}")
    step = max(every_s, (t_b - t_a) / max(max_frames - 1, 1))
    n = min(max_frames, int(math.floor((t_b - t_a) / step + 1e-9)) + 1)
    times = [t_a + j * step for j in range(n)]
    if times[-1] < t_b - 1e-9 and len(times) < max_frames:
        times.append(t_b)
    elif times[-1] < t_b - 1e-9:
        times[-1] = t_b
    return times


def _write_animation(scenario: Scenario, times: Sequence[float], at: Callable[[float], Snapshot], path: str | Path,
                     fps: float, dpi: int) -> Path:
    fr = FrameRenderer(scenario, dpi=dpi)
    frames = [fr.to_palette(fr.draw(at(t), f"{scenario.name}: game replay")) for t in times]
    frame_ms = max(int(round(1000.0 / fps)), 20)
    durations = [frame_ms] * (len(frames) - 1) + [max(2000, frame_ms)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=durations,
                   loop=0, optimize=False, disposal=1)
    return path


def render_animation(scenario: Scenario, record: Iterable[Sequence[Any]], path: str | Path,
                     every_s: float = 2.0, fps: float = 10, max_frames: int = 400, dpi: int = 72,
                     detection_window_s: float = 5.0) -> Path:
    """Write an animated GIF of the whole game: one frame every ``every_s`` of game time.

    If that gives more than ``max_frames`` frames the step grows to fit. Frames are drawn
    by one reused :class:`FrameRenderer` and mapped to a fixed palette; the last frame is
    held for 2 s. Same record -> same bytes.
    """
    snaps = build_snapshots(scenario, record, detection_window_s)
    times = _animation_times(snaps[0].t_s, key_moments(snaps)["fig6_tf"], every_s, fps, max_frames)
    return _write_animation(scenario, times, lambda t: snapshot_at(snaps, t), path, fps, dpi)


@dataclass(frozen=True)
class _Mark:
    """What the key moments need of one snapshot (:func:`_moments` reads these attributes)."""

    t_s: float
    game_over: bool
    started: bool
    n_detections_total: int
    n_captured: int
    n_pursuing: int
    deploy_t_s: float | None


def render_stream(scenario: Scenario, stream: Callable[[], Iterable[Sequence[Any]]], out_dir: str | Path, *,
                  frames: bool = True, gif_path: str | Path | None = None, every_s: float = 2.0, fps: float = 10,
                  max_frames: int = 400, detection_window_s: float = 5.0) -> dict[str, Path]:
    """:func:`render_frames` and :func:`render_animation` of a record too long to hold: the same bytes.

    ``stream()`` gives the record in order of ``t_s`` each time it is called (sim's record
    file read back); it is read twice, through :func:`iter_snapshots`: once to find the key
    moments and the animation's times (a few numbers per tick), once to keep only the
    snapshots those times show. Returns the paths by stem (``animation`` for the GIF).
    """
    marks = [_Mark(s.t_s, s.game_over, s.started, s.n_detections_total, s.n_captured, s.n_pursuing, s.deploy_t_s)
             for s in iter_snapshots(scenario, stream(), detection_window_s)]
    as_snaps = cast(Sequence[Snapshot], marks)   # _moments reads only the _Mark attributes
    moments = _moments(as_snaps)
    wanted: list[float] = [t for t, _ in moments.values()] if frames else []
    times: list[float] = []
    if gif_path is not None:
        times = _animation_times(marks[0].t_s, moments["fig6_tf"][0], every_s, fps, max_frames)
        wanted += times
    mark_t = [m.t_s for m in marks]

    keep = {snapshot_index(mark_t, t) for t in wanted}
    chosen: dict[int, Snapshot] = {}
    for i, snap in enumerate(iter_snapshots(scenario, stream(), detection_window_s)):
        if i in keep:
            chosen[i] = snap

    def at(t: float) -> Snapshot:
        return chosen[snapshot_index(mark_t, t)]

    paths: dict[str, Path] = {}
    if frames:
        for p in _write_frames(scenario, moments, at, out_dir, 100):
            paths[p.stem] = p
    if gif_path is not None:
        paths["animation"] = _write_animation(scenario, times, at, gif_path, fps, 72)
    return paths
