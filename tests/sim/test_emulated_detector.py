"""The emulated detector's pure part: sim's target paths, what each FOV sees, declared captures, the truth log rows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocol import scenario as scen
from protocol.frames import GeoFrame
from protocol.messages import Pose, WorldEvent
from sim.emulated_detector import EmulatedDetector
from sim.node import SimNode
from sim.world import TARGET_CAPTURED

SMALL = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml"


def _pose(sid: int, x: float, y: float, t: float = 0.0) -> Pose:
    return Pose(sensor_id=sid, t_s=t, x_m=x, y_m=y, heading_rad=0.0, alt_m=0.0, speed_mps=0.0, source="sim")


def test_its_targets_follow_the_paths_of_sim_s_world_for_the_same_seed() -> None:
    sc = scen.load(SMALL)
    det = EmulatedDetector(sc, 3)
    sim = SimNode(sc, 3)
    dt = sc.game.dt_s
    for k in range(1, 60):
        det.step_to(k * dt)
        sim.world.step(dt)
        np.testing.assert_array_equal(det.world.target_xy, sim.world.target_xy)
        np.testing.assert_array_equal(det.world.target_status, sim.world.target_status)


def test_each_sensor_reports_what_its_fov_holds_ugvs_in_the_aoi_frame_uavs_in_wgs84() -> None:
    sc = scen.load(SMALL)
    det = EmulatedDetector(sc, 1)
    geo = GeoFrame.from_origin(sc.aoi.origin)
    for s in sc.sensors:
        det.on_pose(_pose(s.id, s.x_m, s.y_m))
    seen_frames = set()
    sig = sc.sensing.noise_std_m
    hits = 0
    n = 100
    for k in range(n):
        w = det.world
        # park a UGV on target 0 so that the FOV holds it
        xy = w.target_xy[0]
        det.on_pose(_pose(0, float(xy[0]), float(xy[1]), t=k * sc.game.dt_s))
        reports, rows = det.step_to(k * sc.game.dt_s)
        assert sorted(sid for sid, _ in reports) == [s.id for s in sc.sensors]
        for sid, rep in reports:
            p = det.poses[sid]
            r = sc.sensor(sid).fov_radius_m
            for sg in rep.sightings:
                seen_frames.add((sid, sg.frame))
                x, y = ((float(v) for v in geo.wgs84_to_aoi(*sg.pos)[:2]) if sg.frame == "wgs84" else sg.pos)
                assert math.hypot(x - p.x_m, y - p.y_m) <= r + 6 * sig   # in the FOV (noise aside)
                assert sg.cov_m2 == (sig**2, 0.0, 0.0, sig**2)
        zero = next(row for row in rows if row[1] == 0)
        if zero[6] == "active" and "0" in str(zero[7]).split(";"):
            hits += 1
    assert {f for sid, f in seen_frames if sc.sensor(sid).is_ugv} == {"aoi"}
    assert {f for sid, f in seen_frames if not sc.sensor(sid).is_ugv} <= {"wgs84"}
    assert hits >= 0.7 * n * sc.sensing.p_d   # held by sensor 0's scan about p_d of the time (0.9)


def test_a_declared_capture_holds_the_nearest_target_only_if_it_is_there() -> None:
    sc = scen.load(SMALL)
    det = EmulatedDetector(sc, 1)
    det.step_to(sc.game.dt_s)
    xy = det.world.target_xy
    det.on_pose(_pose(0, float(xy[1, 0]) + 1.0, float(xy[1, 1])))
    det.on_pose(_pose(1, 55.0, 5.0))
    assert det.on_capture(WorldEvent(t_s=0.5, kind="capture", target_id=-1, sensor_id=1)) is None   # nobody near
    assert det.on_capture(WorldEvent(t_s=0.5, kind="capture", target_id=-1, sensor_id=0)) == 1
    assert det.world.target_status[1] == TARGET_CAPTURED and (det.captures_held, det.captures_refused) == (1, 1)
    before = det.world.target_xy[1].copy()
    _, rows = det.step_to(2 * sc.game.dt_s)
    np.testing.assert_array_equal(det.world.target_xy[1], before)   # a captured target stays put
    assert next(r for r in rows if r[1] == 1)[6] == "captured"
    assert float(next(r for r in rows if r[1] == 1)[0]) == 2 * sc.game.dt_s


def test_a_pose_stamped_ahead_of_the_clock_is_ignored() -> None:
    sc = scen.load(SMALL)
    det = EmulatedDetector(sc, 1)
    det.on_pose(_pose(2, 30.0, 30.0, t=4.0))   # a bridge's own clock before the first Tick
    assert 2 not in det.poses and det.poses_ahead == 1
    det.on_pose(_pose(2, 31.0, 30.0, t=0.5))
    det.step_to(2.0)
    det.on_pose(_pose(2, 32.0, 30.0, t=2.5))
    assert det.poses[2].x_m == 32.0
