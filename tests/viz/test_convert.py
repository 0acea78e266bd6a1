"""Game messages -> Foxglove schemas, decoded back through protobuf and checked against the input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from protocol import scenario as scen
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
from protocol.scenario import Scenario
from sim.game import GameResult, play_in_process
from sim.metrics import sorted_record
from sim.render import COLOURS
from viz import convert
from viz.convert import GameView, ViewMessage, convert_record

from .foxglove_wire import decode_view

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"

# WGS84, written out independently of protocol/frames.py
A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return scen.load(SMALL)


def test_wgs84_of_known_points(sc: Scenario) -> None:
    """The AOI origin is the scenario's origin; 50 m north / east follow the meridian and prime-vertical radii
    (at the point's ellipsoidal height: the origin's altitude is taken as one)."""
    o = sc.aoi.origin
    v = GameView(sc, p_s=False)
    lat, lon, h = v.wgs84(0.0, 0.0, 0.0)
    assert lat == pytest.approx(o.lat_deg, abs=1e-12) and lon == pytest.approx(o.lon_deg, abs=1e-12)
    assert h == pytest.approx(o.alt_m, abs=1e-6)
    phi = math.radians(o.lat_deg)
    m = A * (1 - E2) / (1 - E2 * math.sin(phi) ** 2) ** 1.5     # meridional radius of curvature
    n = A / math.sqrt(1 - E2 * math.sin(phi) ** 2)               # prime vertical radius of curvature
    lat, lon, h = v.wgs84(0.0, 50.0, 15.0)
    assert lat - o.lat_deg == pytest.approx(math.degrees(50.0 / (m + o.alt_m + 15.0)), abs=2e-9)  # ~0.2 mm
    assert lon == pytest.approx(o.lon_deg, abs=2e-9)
    assert h == pytest.approx(o.alt_m + 15.0, abs=1e-3)
    lat, lon, _ = v.wgs84(50.0, 0.0, 0.0)
    assert lon - o.lon_deg == pytest.approx(math.degrees(50.0 / ((n + o.alt_m) * math.cos(phi))), abs=2e-9)
    assert lat == pytest.approx(o.lat_deg, abs=2e-9)
    # Canberra (the origin of small.toml is CMAC, ArduPilot's SITL home): south and east hemispheres
    assert lat < 0 < lon


def _env(msg: Message, src: str = "sim", seq: int = 1) -> Envelope:
    return Envelope(msg, src, seq)


def _stream(sc: Scenario) -> list[tuple[str, Envelope]]:
    """Two ticks of a made-up game: sensor 0 pursuing track 7, a detection, a capture."""
    cov = np.zeros((4, 4))
    cov[:2, :2] = [[5.0, 4.0], [4.0, 5.0]]          # 2-sigma ellipse: semi-axes 6 and 2 at 45 degrees
    cov[2:, 2:] = np.eye(2) * 0.1
    track = TrackState(track_id=7, x_m=20.0, y_m=30.0, vx_mps=0.0, vy_mps=0.3, cov=tuple(cov.ravel()),
                       status="partial", n_sensors=1, n_updates=3, last_update_t_s=0.0, pursuer_id=0)
    truth = Truth(t_s=0.0, targets=(TruthTarget(target_id=0, x_m=21.0, y_m=29.0, heading_rad=0.0, speed_mps=0.3,
                                                state="active", detected_by=(2,)),
                                    TruthTarget(target_id=1, x_m=5.0, y_m=5.0, heading_rad=1.0, speed_mps=0.3,
                                                state="active", detected_by=())),
                  sensors=tuple(TruthSensor(sensor_id=s.id, x_m=s.x_m, y_m=s.y_m, heading_rad=0.0)
                                for s in sc.sensors))
    return [
        ("clock", _env(Tick(seq=0, t_s=0.0, dt_s=0.5))),
        ("world/event", _env(WorldEvent(t_s=0.0, kind="start", target_id=-1, sensor_id=-1))),
        ("sensor/2/pose", _env(Pose(sensor_id=2, t_s=0.0, x_m=30.0, y_m=30.0, heading_rad=0.0, alt_m=15.0,
                                    speed_mps=0.0, source="sim"))),
        ("sensor/0/assignment", _env(Assignment(sensor_id=0, t_s=0.0, mode="pursue", track_id=7, goal_x_m=20.0,
                                                goal_y_m=30.0), "fusion")),
        ("sensor/1/assignment", _env(Assignment(sensor_id=1, t_s=0.0, mode="detect", track_id=-1, goal_x_m=0.0,
                                                goal_y_m=0.0), "fusion")),
        ("sensor/0/plan", _env(Plan(sensor_id=0, t_s=0.0, mode="pursue", alt_m=0.0,
                                    waypoints=((10.0, 15.0), (15.0, 22.0), (20.0, 30.0))), "sensor/0")),
        ("sensor/2/detection", _env(Detection(sensor_id=2, t_s=0.0, scan=0, sensor_x_m=30.0, sensor_y_m=30.0,
                                              fov_radius_m=18.0, sigma_m=0.5, points=((21.2, 29.1),)), "sensor/2")),
        ("fusion/tracks", _env(Tracks(t_s=0.0, tracks=(track,)), "fusion")),
        ("world/truth", _env(truth)),
        ("world/event", _env(WorldEvent(t_s=0.5, kind="capture", target_id=0, sensor_id=0))),
        ("clock", _env(Tick(seq=1, t_s=0.5, dt_s=0.5))),
    ]


def _frame(sc: Scenario) -> tuple[GameView, dict[str, list[ViewMessage]]]:
    v = GameView(sc, p_s=False)
    out = []
    for rel, env in _stream(sc):
        out += v.feed(rel, env)
    by: dict[str, list[ViewMessage]] = {}
    for vm in out:
        by.setdefault(vm.topic, []).append(vm)
    return v, by


def _rgba(hex_colour: str) -> list[float]:
    c = hex_colour.lstrip("#")
    return [int(c[i:i + 2], 16) / 255 for i in (0, 2, 4)]


def test_one_frame_per_tick_when_time_moves_past_the_truth(sc: Scenario) -> None:
    v, by = _frame(sc)
    assert len(by[convert.T_SENSORS]) == 1 and by[convert.T_SENSORS][0].t_s == 0.0
    assert not v.pending
    assert [decode_view(m)["message"] for m in by[convert.T_EVENTS]] == [
        "game start at t = 0.0 s", "target 0 captured by sensor 0 at t = 0.5 s"]


def test_sensors_in_the_papers_colours_with_fov(sc: Scenario) -> None:
    _, by = _frame(sc)
    upd = decode_view(by[convert.T_SENSORS][0])
    assert upd["deletions"][0]["type"] == "ALL"
    ents = {e["id"]: e for e in upd["entities"]}
    assert sorted(ents) == ["sensor/0", "sensor/1", "sensor/2"]
    colours = {sid: ents[f"sensor/{sid}"]["cubes"][0]["color"] for sid in (0, 1, 2)}
    for sid, name in ((0, "ugv_pursue"), (1, "ugv_detect"), (2, "uav")):
        assert [colours[sid][k] for k in "rgb"] == pytest.approx(_rgba(COLOURS[name]), abs=1e-6)
        e = ents[f"sensor/{sid}"]
        assert e["frameId"] == "aoi"
        s = sc.sensors[sid]
        assert e["cylinders"][0]["size"]["x"] == pytest.approx(2 * s.fov_radius_m)
        rim = np.array([[p["x"], p["y"]] for p in e["lines"][0]["points"]])
        pos = e["cubes"][0]["pose"]["position"]
        assert np.allclose(np.hypot(rim[:, 0] - pos["x"], rim[:, 1] - pos["y"]), s.fov_radius_m)
    uav = ents["sensor/2"]["cubes"][0]["pose"]["position"]
    assert (uav["x"], uav["y"]) == (30.0, 30.0) and uav["z"] > 15.0   # at its altitude


def test_track_ellipse_arrow_and_c_target(sc: Scenario) -> None:
    _, by = _frame(sc)
    ents = {e["id"]: e for e in decode_view(by[convert.T_TRACKS][0])["entities"]}
    tr = ents["track/7"]
    ring = np.array([[p["x"], p["y"]] for p in tr["lines"][0]["points"]]) - [20.0, 30.0]
    r = np.hypot(ring[:, 0], ring[:, 1])
    assert r.max() == pytest.approx(6.0, rel=0.01) and r.min() == pytest.approx(2.0, rel=0.01)  # hand-worked
    d2 = np.einsum("ni,ij,nj->n", ring, np.linalg.inv([[5.0, 4.0], [4.0, 5.0]]), ring)
    assert np.allclose(d2, 4.0, atol=1e-9)                             # on the 2-sigma level set
    arrow = tr["arrows"][0]
    q = arrow["pose"]["orientation"]
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(math.pi / 2)   # along the velocity (north)
    assert arrow["shaftLength"] + arrow["headLength"] == pytest.approx(0.3 * convert.ARROW_S)
    ct = decode_view(by[convert.T_CTARGETS][0])["entities"]
    assert [e["id"] for e in ct] == ["c_target/7"] and len(ct[0]["triangles"][0]["indices"]) % 3 == 0


def test_targets_detections_plans_tf_fixes_metrics(sc: Scenario) -> None:
    _, by = _frame(sc)
    tg = {e["id"]: e for e in decode_view(by[convert.T_TARGETS][0])["entities"]}
    assert sorted(tg) == ["target/0", "target/1"]
    det = decode_view(by[convert.T_DETECTIONS][0])["entities"][0]
    assert len(det["triangles"][0]["points"]) == 6                     # one diamond
    assert [det["triangles"][0]["color"][k] for k in "rgb"] == pytest.approx(_rgba(COLOURS["detection"]), abs=1e-6)
    plan = decode_view(by[convert.T_PLANS][0])["entities"]
    assert [e["id"] for e in plan] == ["plan/0"] and len(plan[0]["lines"][0]["points"]) == 3
    tf = {t["childFrameId"]: t for t in decode_view(by[convert.T_TF][0])["transforms"]}
    assert sorted(tf) == ["sensor_0", "sensor_1", "sensor_2", "target_0", "target_1"]
    assert tf["sensor_2"]["translation"]["z"] == 15.0 and tf["sensor_2"]["parentFrameId"] == "aoi"
    fix = decode_view(by[convert.map_topic("sensor", 2)][0])
    v = GameView(sc, p_s=False)
    lat, lon, h = v.wgs84(30.0, 30.0, 15.0)
    assert (fix["latitude"], fix["longitude"], fix["altitude"]) == (lat, lon, h)
    m = by[convert.T_METRICS][0]
    assert m.json_schema is not None and m.message["targets"] == 2 and m.message["pursuing"] == 1
    assert m.message["tracks_partial"] == 1 and m.message["detections"] == 1


@pytest.fixture(scope="module")
def small_game(sc: Scenario) -> GameResult:
    return play_in_process(sc, 1)


def test_a_whole_game_one_frame_per_tick_and_metrics_p_s(sc: Scenario, small_game: GameResult) -> None:
    outs = list(convert_record(sc, sorted_record(small_game.record)))
    ticks = sorted({env.t_s for rel, env in small_game.record if rel == "world/truth"})
    frames = [vm for vm in outs if vm.topic == convert.T_SENSORS]
    assert [vm.t_s for vm in frames] == ticks
    for vm in frames[:: max(1, len(frames) // 10)]:
        ids = sorted(e["id"] for e in decode_view(vm)["entities"])
        assert ids == [f"sensor/{s.id}" for s in sc.sensors]
    # P_S (eq. 19) samples: the same series metrics.json holds
    last = [vm.message for vm in outs if vm.topic == convert.T_METRICS][-1]
    p_s = {}
    for vm in outs:
        if vm.topic == convert.T_METRICS and "p_s" in vm.message:
            p_s[vm.message["p_s_t_s"]] = vm.message["p_s"]
    assert [[t, p] for t, p in sorted(p_s.items())] == small_game.metrics["p_s"]
    g = small_game.metrics["game"]
    assert (last["captured"], last["escaped"]) == (g["captured"], g["escaped"])
    logs = [decode_view(vm)["message"] for vm in outs if vm.topic == convert.T_EVENTS]
    assert sum("captured by" in m for m in logs) == g["captured"]
