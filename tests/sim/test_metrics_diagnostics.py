"""The per-game diagnostics of capture (sim.metrics, issue 20) on a hand-made record whose
every figure is worked out by hand in the docstrings."""

from __future__ import annotations

from pathlib import Path

import pytest
from msgspec.structs import replace

from protocol import scenario as scen
from protocol.messages import (
    Assignment,
    Envelope,
    Pose,
    Tracks,
    TrackState,
    Truth,
    TruthSensor,
    TruthTarget,
    WorldEvent,
)
from sim.metrics import build_metrics

SMALL = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml"  # L = 60 m; UGVs 0, 1; UAV 2


def _track(tid: int, x: float, y: float, status: str, pursuer: int) -> TrackState:
    return TrackState(track_id=tid, x_m=x, y_m=y, vx_mps=0.0, vy_mps=0.0, cov=(0.0,) * 16, status=status,
                      n_sensors=2 if status == "full" else 1, n_updates=1, last_update_t_s=0.0, pursuer_id=pursuer,
                      existence=1.0, confirmed=True)


def _record() -> list[tuple[str, Envelope]]:
    """21 ticks of 1 s. Target 0 at (2t, 30), captured at t = 20: track 7 partial t = 3-7, full
    and unpursued at t = 8, pursued by UGV 0 at t = 9; no track at t = 10, 11 (lost in pursuit);
    track 9 full, pursued by UGV 1, t = 12-19. Target 1 at (t - 5, 50) from t = 5, escapes at
    t = 15: track 5 partial, unpursued, t = 6-14. UGV 0 pursues t = 9-11 towards (70, 30), outside
    the 60 m AOI; UGV 1 pursues t = 12-19 towards (40, 30); both detect otherwise. UGV 0 drives
    from (0, 0) to (300, 400): 500 m."""
    rec: list[tuple[str, Envelope]] = []
    seq = {"sim": 0, "fusion": 0}

    def put(rel: str, src: str, msg: object) -> None:
        seq[src] += 1
        rec.append((rel, Envelope(msg=msg, src=src, seq=seq[src])))  # type: ignore[arg-type]

    for t in range(21):
        tf = float(t)
        tgs = [TruthTarget(target_id=0, x_m=2.0 * tf, y_m=30.0, heading_rad=0.0, speed_mps=2.0,
                           state="captured" if t >= 20 else "active", detected_by=())]
        if t >= 5:
            tgs.append(TruthTarget(target_id=1, x_m=tf - 5.0, y_m=50.0, heading_rad=0.0, speed_mps=1.0,
                                   state="escaped" if t >= 15 else "active", detected_by=()))
        sens = tuple(TruthSensor(sensor_id=i, x_m=50.0, y_m=50.0, heading_rad=0.0) for i in range(3))
        put("world/truth", "sim", Truth(t_s=tf, targets=tuple(tgs), sensors=sens))
        if t in (0, 20):
            put("sensor/0/pose", "sim", Pose(sensor_id=0, t_s=tf, x_m=15.0 * t, y_m=20.0 * t, heading_rad=0.0,
                                             alt_m=0.0, speed_mps=0.0, source="sim"))
        if t == 15:
            put("world/event", "sim", WorldEvent(t_s=tf, kind="escape", target_id=1, sensor_id=-1))
        if t == 20:
            put("world/event", "sim", WorldEvent(t_s=tf, kind="capture", target_id=0, sensor_id=1))
            put("world/event", "sim", WorldEvent(t_s=tf, kind="game_over", target_id=-1, sensor_id=-1))
        tracks = []
        if 3 <= t <= 9:
            tracks.append(_track(7, 2.0 * tf + 0.5, 30.0, "full" if t >= 8 else "partial", 0 if t == 9 else -1))
        if 12 <= t <= 19:
            tracks.append(_track(9, 2.0 * tf, 30.0, "full", 1))
        if 6 <= t <= 14:
            tracks.append(_track(5, tf - 5.0, 50.3, "partial", -1))
        put("fusion/tracks", "fusion", Tracks(t_s=tf, tracks=tuple(tracks)))
        for sid, pursuing, goal in ((0, 9 <= t <= 11, (70.0, 30.0)), (1, 12 <= t <= 19, (40.0, 30.0))):
            mode = "pursue" if pursuing else "detect"
            gx, gy = goal if pursuing else (0.0, 0.0)
            put(f"sensor/{sid}/assignment", "fusion",
                Assignment(sensor_id=sid, t_s=tf, mode=mode, track_id=7 if sid == 0 else 9, goal_x_m=gx, goal_y_m=gy))
    return rec


def test_capture_diagnostics_by_hand() -> None:
    """first -> full: target 0, 8 - 3 = 5 s (target 1 never full); first -> capture 20 - 3 = 17 s;
    target 0 had pursuers {0, 1}; one loss in pursuit (t = 10, after a pursued t = 9); target 1
    escaped unpursued, detected, never full; UGV 0's intercept outside the AOI at t = 9, 10, 11:
    3 s; target 0 full without a pursuer at t = 8: 1 s. UGVs in detection mode while a tracked
    target waits (t = 3-14): both at t = 3-8 (12), UGV 1 at t = 9-11 (3), UGV 0 at t = 12-14 (3):
    18 UGV-s. One capture for 0.5 km: 2 captures per km."""
    sc = scen.load(SMALL)
    sc = replace(sc, game=replace(sc.game, dt_s=1.0, k=2, t_max_s=20.0))
    m = build_metrics(sc, _record(), seed=0, strategy="paper")
    d = m["diagnostics"]
    assert d == {
        "first_to_full_s": 5.0, "first_to_capture_s": 17.0, "pursuers_per_full_target": 2.0,
        "lost_in_pursuit": 1, "escaped_in_pursuit": 0, "escaped_never_detected": 0, "escaped_never_full": 1,
        "intercept_outside_s": 3.0, "full_unpursued_s": 1.0, "ugv_detect_while_tracked_s": 18.0,
    }
    assert m["targets"]["0"]["pursuers"] == [0, 1] and m["targets"]["0"]["lost_in_pursuit"] == 1
    assert m["targets"]["1"]["escaped_in_pursuit"] is False
    g = m["game"]
    assert {k: g[k] for k in d} == d
    assert g["captures_per_km"] == pytest.approx(2.0)
