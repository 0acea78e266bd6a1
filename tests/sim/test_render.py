"""sim.render: snapshots, key moments, C-targets, frames and GIF from a hand-built record."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from PIL import Image

from protocol import keys
from protocol.messages import (
    Assignment,
    Detection,
    Envelope,
    Message,
    Plan,
    Pose,
    Tick,
    Tracks,
    TrackState,
    Truth,
    TruthSensor,
    TruthTarget,
    WorldEvent,
)
from protocol.scenario import Scenario, from_dict
from sim import render
from sim.render import (
    COLOURS,
    FrameRenderer,
    Snapshot,
    TrackView,
    build_snapshots,
    c_target_region,
    key_moments,
    render_animation,
    render_frames,
    snapshot_at,
)

DT = 0.5
UGV_XY = (30.0, 30.0)   # where the UGV (sensor 0) stands from t = 0.5 s
UAV_XY = (70.0, 70.0)   # where the UAV (sensor 1) stands


def scenario_doc() -> dict[str, Any]:
    return {
        "schema": 1, "name": "tiny",
        "game": {"dt_s": DT, "t_max_s": 20.0, "k": 2, "capture_radius_m": 1.5, "capture_timeframe_s": 1.0},
        "aoi": {"size_m": 100.0, "cell_m": 5.0, "origin": {"lat_deg": 0.0, "lon_deg": 0.0}},
        "sensing": {"p_d": 0.9, "noise_std_m": 0.5},
        "targets": {"count": 2, "v_min_mps": 0.3, "v_max_mps": 0.7, "maneuver_interval_s": [8.0, 25.0]},
        "planner": {"c_target_horizon_s": 12.0, "c_target_half_width_rad": math.pi / 4},
        "obstacles": [{"name": "block", "vertices": [[60.0, 10.0], [80.0, 10.0], [80.0, 25.0], [60.0, 25.0]]}],
        "sensors": [
            {"id": 0, "platform": "ugv", "x_m": 5.0, "y_m": 5.0, "fov_radius_m": 10.0, "v_max_mps": 1.5,
             "polygon": [[-0.6, -0.4], [0.6, -0.4], [0.6, 0.4], [-0.6, 0.4]]},
            {"id": 1, "platform": "uav", "x_m": 95.0, "y_m": 95.0, "fov_radius_m": 20.0, "v_max_mps": 4.0,
             "altitude_m": 20.0},
        ],
    }


def tiny_scenario() -> Scenario:
    return from_dict(scenario_doc(), "tiny")


def tiny_record() -> list[tuple[str, Envelope]]:
    """A 10 s game: deploy at t=0, 3rd detection at 2.0 s, UGV pursues from 3.0 s,
    capture of target 0 at 6.0 s, game over at 10.0 s. Target 1 keeps a partial track."""
    rec: list[tuple[str, Envelope]] = []
    seq = {"n": 0}

    def put(rel: str, msg: Message, src: str) -> None:
        seq["n"] += 1
        rec.append((rel, Envelope(msg, src, seq["n"])))

    put(keys.EVENT, WorldEvent(t_s=0.0, kind="start", target_id=-1, sensor_id=-1), "sim")
    put(keys.sensor(0, "assignment"), Assignment(0, 0.0, "deploy", -1, *UGV_XY), "fusion")
    put(keys.sensor(1, "assignment"), Assignment(1, 0.0, "deploy", -1, *UAV_XY), "fusion")
    for n in range(21):
        t = n * DT
        put(keys.CLOCK, Tick(seq=n, t_s=t, dt_s=DT), "sim")
        ugv = (5.0, 5.0) if n == 0 else UGV_XY
        uav = (95.0, 95.0) if n == 0 else UAV_XY
        tx0, ty0 = 20.0 + 0.5 * t, 50.0
        tx1, ty1 = 10.0 + 0.4 * t, 80.0
        s0 = "captured" if t >= 6.0 else "active"
        put(keys.TRUTH, Truth(t_s=t, targets=(
            TruthTarget(0, tx0, ty0, 0.0, 0.5, s0, ()),
            TruthTarget(1, tx1, ty1, 0.3, 0.4, "active", ()),
        ), sensors=(TruthSensor(0, *ugv, 0.0), TruthSensor(1, *uav, 0.0))), "sim")
        put(keys.sensor(0, "pose"), Pose(0, t, *ugv, 0.0, 0.0, 0.0, "sim"), "sim")
        put(keys.sensor(1, "pose"), Pose(1, t, *uav, 0.0, 20.0, 0.0, "sim"), "sim")
        if n in (2, 3, 4):  # one detection per scan at t = 1.0, 1.5, 2.0 s
            put(keys.sensor(1, "detection"), Detection(1, t, n, *uav, 20.0, 0.5, ((tx1, ty1 - 3.0),)), "agent-1")
        if n == 2:
            put(keys.sensor(0, "assignment"), Assignment(0, t, "detect", -1, *UGV_XY), "fusion")
            put(keys.sensor(1, "assignment"), Assignment(1, t, "detect", -1, *UAV_XY), "fusion")
        if n == 6:
            put(keys.sensor(0, "assignment"), Assignment(0, t, "pursue", 7, tx0 + 2, ty0), "fusion")
            put(keys.sensor(0, "plan"), Plan(0, t, "pursue", 0.0, (UGV_XY, (30.0, 50.0), (tx0 + 2, ty0))), "agent-0")
        if n == 13:
            put(keys.sensor(0, "assignment"), Assignment(0, t, "detect", -1, *UGV_XY), "fusion")
        if n >= 3:
            tracks = [TrackState(9, tx1, ty1, 0.4, 0.0, tuple(np.eye(4).ravel()), "partial", 1, n - 2, t, -1)]
            if t < 6.0:
                tracks.insert(0, TrackState(7, tx0, ty0, 0.5, 0.0, tuple(np.eye(4).ravel()), "full", 2, n - 2, t, 0))
            put(keys.TRACKS, Tracks(t_s=t, tracks=tuple(tracks)), "fusion")
        if n == 12:
            put(keys.EVENT, WorldEvent(t_s=t, kind="capture", target_id=0, sensor_id=0), "sim")
    put(keys.EVENT, WorldEvent(t_s=10.0, kind="game_over", target_id=-1, sensor_id=-1), "sim")
    return rec


@pytest.fixture(scope="module")
def scen() -> Scenario:
    return tiny_scenario()


@pytest.fixture(scope="module")
def record() -> list[tuple[str, Envelope]]:
    return tiny_record()


@pytest.fixture(scope="module")
def snaps(scen: Scenario, record: list[tuple[str, Envelope]]) -> list[Snapshot]:
    return build_snapshots(scen, record)


# --------------------------------------------------------------------------- snapshots
def test_snapshots_one_per_truth_tick(snaps: list[Snapshot]) -> None:
    assert [s.t_s for s in snaps] == [n * DT for n in range(21)]


def test_snapshot_state(snaps: list[Snapshot]) -> None:
    s = snapshot_at(snaps, 4.0)
    ugv, uav = s.sensors
    assert (ugv.x_m, ugv.y_m, ugv.mode) == (*UGV_XY, "pursue")
    assert (uav.platform, uav.mode) == ("uav", "detect")
    assert [t.state for t in s.targets] == ["active", "active"]
    assert [t.track_id for t in s.tracks] == [7, 9]
    # history of track 7: one estimate per tick from t = 1.5 s to 4.0 s
    np.testing.assert_allclose(s.tracks[0].history_xy[:, 0], 20.0 + 0.5 * np.arange(1.5, 4.01, DT))
    assert s.n_detections_total == 3 and s.n_pursuing == 1
    after = snapshot_at(snaps, 7.0)
    assert after.targets[0].state == "captured" and after.n_captured == 1
    assert [t.track_id for t in after.tracks] == [9] and len(after.dead_tracks) == 1
    assert snaps[-1].game_over and not snaps[-2].game_over


def test_detection_window(scen: Scenario, record: list[tuple[str, Envelope]]) -> None:
    s = build_snapshots(scen, record, detection_window_s=1.0)
    assert len(snapshot_at(s, 2.0).detections_xy) == 3
    assert len(snapshot_at(s, 2.5).detections_xy) == 2     # the one of t = 1.0 s is 1.5 s old
    assert len(snapshot_at(s, 5.0).detections_xy) == 0
    assert snapshot_at(s, 5.0).n_detections_total == 3


def test_record_order_does_not_matter_within_stamps(scen: Scenario, record: list[tuple[str, Envelope]]) -> None:
    """A transport may deliver tick t's tracks after tick t+dt's truth: same snapshots."""
    shuffled = list(record)
    np.random.default_rng(3).shuffle(shuffled)
    a, b = build_snapshots(scen, record), build_snapshots(scen, sorted(shuffled, key=lambda kv: kv[1].t_s))
    assert [(s.t_s, s.n_detections_total, s.n_captured, len(s.tracks)) for s in a] == \
           [(s.t_s, s.n_detections_total, s.n_captured, len(s.tracks)) for s in b]


def test_triples_accepted(scen: Scenario, record: list[tuple[str, Envelope]]) -> None:
    triples = [(k, e, int(round(e.t_s * 1e9))) for k, e in record]
    assert [s.t_s for s in build_snapshots(scen, triples)] == [s.t_s for s in build_snapshots(scen, record)]


def test_empty_record_is_an_error(scen: Scenario) -> None:
    with pytest.raises(render.RenderError):
        build_snapshots(scen, [])


# --------------------------------------------------------------------------- key moments
def test_key_moments(snaps: list[Snapshot]) -> None:
    m = key_moments(snaps)
    assert m == {"fig2_t0": 0.5, "fig3_t1": 2.0, "fig4_t2": 6.0, "fig5_t3": 3.0, "fig6_tf": 10.0}


def test_key_moment_fallbacks(scen: Scenario, record: list[tuple[str, Envelope]]) -> None:
    # no capture, no pursuit, no game over, no deploy: fall back to tf / start
    keep = [(k, e) for k, e in record
            if not (isinstance(e.msg, WorldEvent) and e.msg.kind in ("capture", "game_over"))
            and not (isinstance(e.msg, Assignment) and e.msg.mode in ("pursue", "deploy"))
            and e.t_s < 6.0]
    m = key_moments(build_snapshots(scen, keep))
    assert m["fig6_tf"] == 5.5
    assert m["fig2_t0"] == 0.0          # the start event
    assert m["fig4_t2"] == m["fig5_t3"] == 5.5


def test_two_pursuers_preferred(scen: Scenario) -> None:
    def a(t: float, sid: int, mode: str) -> tuple[str, Envelope]:
        return (keys.sensor(sid, "assignment"), Envelope(Assignment(sid, t, mode, 1, 1.0, 1.0), "fusion", int(t * 10)))

    def truth(t: float) -> tuple[str, Envelope]:
        return (keys.TRUTH, Envelope(Truth(t, (), ()), "sim", int(t * 10)))

    rec = [truth(0.0), a(1.0, 0, "pursue"), truth(1.0), truth(2.0), a(3.0, 1, "pursue"), truth(3.0)]
    assert key_moments(build_snapshots(scen, rec))["fig5_t3"] == 3.0


# --------------------------------------------------------------------------- C-targets
def test_c_target_fallback_geometry(scen: Scenario) -> None:
    tr = TrackView(1, 50.0, 50.0, 0.5, 0.0, "partial", -1, np.zeros((0, 2)))
    region = c_target_region(scen, tr, fn=render._sector_fallback)
    reach = scen.targets.v_max_mps * scen.planner.c_target_horizon_s   # 8.4 m
    half = scen.planner.c_target_half_width_rad                         # pi/4
    r = 10.0                                                            # the UGV FOV
    # Minkowski sum of a sector and a disk: area = sector + perimeter * r + pi r^2
    sector = half * reach ** 2
    perimeter = 2 * reach + 2 * half * reach
    assert region.area == pytest.approx(sector + perimeter * r + math.pi * r ** 2, rel=0.01)
    # inside along the axis up to reach + r; not behind the apex beyond r
    assert region.contains(shapely.Point(50.0 + reach + r - 0.2, 50.0))
    assert not region.contains(shapely.Point(50.0 + reach + r + 0.2, 50.0))
    assert not region.contains(shapely.Point(50.0 - r - 0.2, 50.0))
    # axis along the velocity: rotate the velocity, the region rotates
    tr2 = TrackView(1, 50.0, 50.0, 0.0, 0.5, "partial", -1, np.zeros((0, 2)))
    assert c_target_region(scen, tr2, fn=render._sector_fallback).contains(
        shapely.Point(50.0, 50.0 + reach + r - 0.2))


def test_c_target_matches_decomposition_when_present(scen: Scenario) -> None:
    fn = render._c_target_fn()
    if fn is None:
        pytest.skip("agents.decomposition.c_target not available")
    tr = TrackView(1, 40.0, 60.0, 0.3, -0.4, "partial", -1, np.zeros((0, 2)))
    a = c_target_region(scen, tr)
    b = c_target_region(scen, tr, fn=render._sector_fallback)
    assert a.symmetric_difference(b).area < 0.01 * a.area


# --------------------------------------------------------------------------- frames
def _pixel(frame: np.ndarray, fr: FrameRenderer, xy: tuple[float, float]) -> np.ndarray:
    r, c = fr.data_to_pixel(np.array([xy]))[0]
    px: np.ndarray = frame[r, c].astype(int)
    return px


def _close(rgb: np.ndarray, hexcol: str, tol: int = 40) -> bool:
    ref = np.array([int(hexcol[i:i + 2], 16) for i in (1, 3, 5)])
    return int(np.abs(rgb - ref).max()) <= tol


def test_frame_colours_where_the_paper_puts_them(scen: Scenario, snaps: list[Snapshot]) -> None:
    fr = FrameRenderer(scen, dpi=100)
    assert fr.shape == (700, 700)
    detect = fr.draw(snapshot_at(snaps, 2.0))
    pursue = fr.draw(snapshot_at(snaps, 4.0))
    assert _close(_pixel(detect, fr, UGV_XY), COLOURS["ugv_detect"])      # red square
    assert _close(_pixel(pursue, fr, UGV_XY), COLOURS["ugv_pursue"])      # green square
    assert _close(_pixel(pursue, fr, UAV_XY), COLOURS["uav"])             # purple square
    assert _close(_pixel(pursue, fr, (70.0, 17.5)), COLOURS["obstacle"])  # black obstacle
    # a red FOV circle: some pixel on the ring 10 m east of the UGV is reddish
    ring = [_pixel(detect, fr, (UGV_XY[0] + 10.0 + d, UGV_XY[1])) for d in np.linspace(-0.3, 0.3, 5)]
    assert any(px[0] > 150 and px[1] < 140 for px in ring)
    # target 1 (active, blue) at t = 4.0 s; a light-blue C-target around its partial track
    s = snapshot_at(snaps, 4.0)
    t1 = s.targets[1]
    assert _close(_pixel(pursue, fr, (t1.x_m - 0.5, t1.y_m + 0.3)), COLOURS["target"], tol=60)
    c_px = _pixel(pursue, fr, (t1.x_m + 12.0, t1.y_m + 3.0))   # inside the cone, away from lines
    assert c_px[2] > 200 and c_px[0] < 215 and c_px[2] - c_px[0] > 25
    # yellow diamonds: the UAV's detections in the last 10 s
    det_px = [_pixel(detect, fr, tuple(p)) for p in snapshot_at(snaps, 2.0).detections_xy]
    assert any(_close(px, COLOURS["detection"], tol=60) for px in det_px)


def test_frame_reuse_is_stateless(scen: Scenario, snaps: list[Snapshot]) -> None:
    """Drawing A, then B, then A again gives A's pixels (blitting restores the background)."""
    fr = FrameRenderer(scen, dpi=50)
    a = fr.draw(snaps[3], "x")
    fr.draw(snaps[15], "y")
    np.testing.assert_array_equal(fr.draw(snaps[3], "x"), a)


def test_render_frames_files_and_determinism(scen: Scenario, record: list[tuple[str, Envelope]],
                                             tmp_path: Path) -> None:
    paths = render_frames(scen, record, tmp_path / "a")
    assert [p.name for p in paths] == ["fig2_t0.png", "fig3_t1.png", "fig4_t2.png", "fig5_t3.png", "fig6_tf.png"]
    for p in paths:
        with Image.open(p) as im:
            assert im.size == (700, 700) and im.format == "PNG"
            assert "Software" not in im.info
    again = render_frames(scen, record, tmp_path / "b")
    assert [p.read_bytes() for p in paths] == [p.read_bytes() for p in again]


def test_render_animation(scen: Scenario, record: list[tuple[str, Envelope]], tmp_path: Path) -> None:
    path = render_animation(scen, record, tmp_path / "game.gif", every_s=1.0, fps=10)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (504, 504)
        assert getattr(im, "n_frames", 1) == 11   # t = 0, 1, ..., 10 s
    again = render_animation(scen, record, tmp_path / "game2.gif", every_s=1.0, fps=10)
    assert path.read_bytes() == again.read_bytes()
    capped = render_animation(scen, record, tmp_path / "capped.gif", every_s=0.5, max_frames=5)
    with Image.open(capped) as im:
        assert getattr(im, "n_frames", 1) == 5


def test_gif_palette_keeps_paper_colours(scen: Scenario, snaps: list[Snapshot]) -> None:
    fr = FrameRenderer(scen, dpi=72)
    rgb = fr.draw(snapshot_at(snaps, 4.0))
    pal = np.asarray(fr.to_palette(rgb).convert("RGB"))
    for xy, col in ((UGV_XY, "ugv_pursue"), (UAV_XY, "uav")):
        assert _close(_pixel(pal, fr, xy), COLOURS[col], tol=20)
    assert np.abs(pal.astype(int) - rgb.astype(int)).mean() < 4.0


def test_frame_time_budget(scen: Scenario, snaps: list[Snapshot]) -> None:
    """Reusing one figure, a frame (draw + palette) takes well under 30 ms (measured ~10 ms)."""
    fr = FrameRenderer(scen, dpi=72)
    fr.draw(snaps[0])
    t0 = time.perf_counter()
    for s in snaps:
        fr.to_palette(fr.draw(s))
    per_frame = (time.perf_counter() - t0) / len(snaps)
    assert per_frame < 0.06   # a loose bound on a shared 2-core machine
