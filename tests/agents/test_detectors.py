"""agents.detectors and the agent's side of the world outside: plugins, screening, declared captures."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agents.detectors import (
    DetectorError,
    SensorState,
    covariance_problem,
    load_detector,
    screen,
    sigma_of,
)
from agents.node import AgentNode
from protocol import keys
from protocol import scenario as scen
from protocol.frames import WGS84_A_M, WGS84_E2, GeoFrame
from protocol.messages import (
    Assignment,
    DeclaredEvent,
    Detection,
    Envelope,
    Pose,
    SensorReport,
    Sighting,
    Tick,
    Tracks,
    TrackState,
    decode,
    encode,
)

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"
ISO = (0.25, 0.0, 0.0, 0.25)


def _aoi(x: float, y: float, cov: tuple[float, ...] = ISO) -> Sighting:
    return Sighting(frame="aoi", pos=(x, y), cov_m2=cov, label="", confidence=1.0)


class FixedDetector:
    """A plugin for the tests: sees one target 2 m east of the sensor, and a mistake of each kind."""

    def __init__(self, scenario: scen.Scenario, sensor_id: int) -> None:
        self.sensor_id = sensor_id
        self.calls: list[SensorState] = []

    def detect(self, sensor: SensorState) -> list[Sighting]:
        self.calls.append(sensor)
        return [_aoi(sensor.x_m + 2.0, sensor.y_m),
                _aoi(sensor.x_m + 100.0, sensor.y_m),                     # far outside the FOV
                _aoi(sensor.x_m, sensor.y_m, (1.0, 0.5, 0.0, 1.0)),        # not symmetric
                _aoi(math.nan, sensor.y_m)]                                # not a position


class NoDetect:
    def __init__(self, scenario: scen.Scenario, sensor_id: int) -> None:
        pass


class Exploding:
    def __init__(self, scenario: scen.Scenario, sensor_id: int) -> None:
        raise RuntimeError("no camera on /dev/video0")


def _state(x: float = 20.0, y: float = 20.0, r: float = 10.0) -> SensorState:
    return SensorState(sensor_id=0, t_s=1.0, x_m=x, y_m=y, heading_rad=0.0, alt_m=0.0, fov_radius_m=r)


# ----------------------------------------------------------------------------- covariance
@pytest.mark.parametrize(("cov", "problem"), [
    ((1.0, 0.2, 0.2, 2.0), None),
    ((1.0, 0.2, 0.3, 2.0), "not symmetric"),
    ((1.0, 2.0, 2.0, 1.0), "not positive definite"),   # eigenvalues 3 and -1
    ((0.0, 0.0, 0.0, 1.0), "not positive definite"),   # singular
    ((-1.0, 0.0, 0.0, -1.0), "not positive definite"),
    ((1.0, math.nan, math.nan, 1.0), "not finite"),
    ((math.inf, 0.0, 0.0, 1.0), "not finite"),
])
def test_covariance_problems(cov: tuple[float, ...], problem: str | None) -> None:
    assert covariance_problem(cov) == problem


def test_covariance_check_and_sigma_agree_with_numpy() -> None:
    rng = np.random.default_rng(7)
    for _ in range(500):
        a, d = rng.uniform(-1, 3, 2)
        b = rng.uniform(-2, 2)
        C = np.array([[a, b], [b, d]])
        lam = np.linalg.eigvalsh(C)   # independent: numpy's symmetric eigen-solver
        cov = (a, b, b, d)
        if abs(lam.min()) < 1e-9:
            continue   # on the boundary: rounding decides, either answer is right
        assert (covariance_problem(cov) is None) == bool(lam.min() > 0)
        if lam.min() > 0:
            assert math.isclose(sigma_of(cov), math.sqrt(lam.max()), rel_tol=1e-12)


# ----------------------------------------------------------------------------- screening
def test_wgs84_sightings_land_where_the_aoi_frame_says() -> None:
    sc = scen.load(SMALL)
    o = sc.aoi.origin
    frame = GeoFrame.from_origin(o)
    x, y = 24.0, 13.0
    lat, lon, _ = frame.aoi_to_wgs84(x, y, 0.0)
    got = screen([Sighting(frame="wgs84", pos=(float(lat), float(lon)), cov_m2=ISO, label="car", confidence=0.5)],
                 _state(), frame, report_t_s=1.0, now_s=1.0, dt_s=0.5, default_sigma_m=0.5)
    assert got.points and math.hypot(got.points[0][0] - x, got.points[0][1] - y) < 1e-6
    # independently: the local radii of curvature of the ellipsoid at the origin (flat over 30 m to < 0.1 mm)
    phi = math.radians(o.lat_deg)
    w = math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
    r_n, r_m = WGS84_A_M / w + o.alt_m, WGS84_A_M * (1.0 - WGS84_E2) / w**3 + o.alt_m   # at the origin's height
    east = math.radians(float(lon) - o.lon_deg) * r_n * math.cos(phi)
    north = math.radians(float(lat) - o.lat_deg) * r_m
    assert abs(east - x) < 1e-4 and abs(north - y) < 1e-4
    assert got.labels == ("car",) and got.confidences == (0.5,)


def test_untrustworthy_sightings_are_dropped_and_counted() -> None:
    frame = GeoFrame(-35.0, 149.0, 0.0)
    s = _state()
    sightings = [
        _aoi(25.0, 20.0, (0.25, 0.0, 0.0, 1.0)),          # kept: 5 m away, sigma 1
        _aoi(31.5, 20.0),                                  # kept: beyond r = 10 by 1.5 m, within 3 sigma + slack
        _aoi(40.0, 20.0),                                  # far outside the FOV
        _aoi(20.0, 21.0, (1.0, 0.2, -0.2, 1.0)),           # not symmetric
        _aoi(20.0, 21.0, (1.0, 0.0, 0.0, -1.0)),           # not positive definite
        _aoi(20.0, 21.0, (1.0, 0.0, 0.0, math.nan)),       # not finite
        _aoi(math.inf, 21.0),                              # no position
        Sighting(frame="utm", pos=(1.0, 2.0), cov_m2=ISO, label="", confidence=1.0),   # no such frame
    ]
    got = screen(sightings, s, frame, report_t_s=1.0, now_s=1.0, dt_s=0.5, default_sigma_m=0.5)
    assert got.points == ((25.0, 20.0), (31.5, 20.0))
    assert got.sigma_m == 1.0   # the worst axis of the worst kept sighting
    assert dict(got.dropped) == {"outside_fov": 1, "bad_covariance": 3, "bad_position": 2}
    future = screen(sightings, s, frame, report_t_s=2.0, now_s=1.0, dt_s=0.5, default_sigma_m=0.5)
    assert future.points == () and dict(future.dropped) == {"future": len(sightings)}


# ----------------------------------------------------------------------------- plugins
def test_a_plugin_is_loaded_from_its_module_and_called_with_pose_and_time() -> None:
    sc = scen.load(SMALL)
    det = load_detector("tests.agents.test_detectors:FixedDetector", sc, 0)
    node = AgentNode(sc, 0, world="external", detector=det)
    pose = Pose(sensor_id=0, t_s=1.0, x_m=10.0, y_m=15.0, heading_rad=0.3, alt_m=0.0, speed_mps=0.0, source="sim")
    out = node.on_tick(Tick(seq=2, t_s=1.0, dt_s=0.5), [("sensor/0/pose", Envelope(pose, "sim", 1))])
    dets = [m for rel, m in out if rel == "sensor/0/detection"]
    assert len(dets) == 1 and isinstance(dets[0], Detection)
    assert dets[0].points == ((12.0, 15.0),) and dets[0].t_s == 1.0 and dets[0].sigma_m == 0.5
    assert (det.calls[0].x_m, det.calls[0].y_m, det.calls[0].heading_rad, det.calls[0].t_s) == (10.0, 15.0, 0.3, 1.0)
    st = node.stats
    assert (st["dropped_outside_fov"], st["dropped_bad_covariance"], st["dropped_bad_position"]) == (1, 1, 1)


@pytest.mark.parametrize(("spec", "says"), [
    ("agents.detectors", "expected package.module:Class"),
    ("no_such_package.camera:Yolo", "cannot import 'no_such_package.camera'"),
    ("tests.agents.test_detectors:Nope", "has no 'Nope'"),
    ("agents.detectors:DROP_REASONS", "is not a class or a function"),
    ("tests.agents.test_detectors:NoDetect", "has no detect(sensor) method"),
    ("tests.agents.test_detectors:Exploding", "failed: RuntimeError: no camera on /dev/video0"),
])
def test_bad_detector_specs_are_one_clear_error(spec: str, says: str) -> None:
    with pytest.raises(DetectorError, match=None) as err:
        load_detector(spec, scen.load(SMALL), 0)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_a_bad_detector_flag_is_one_line_and_exit_2() -> None:
    r = subprocess.run([sys.executable, "-m", "agents.sensor", "--id", "0", "--detector", "no_such_package.cam:X",
                        "--insecure"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot import 'no_such_package.cam'" in lines[0] and "Traceback" not in r.stderr


# ----------------------------------------------------------------------------- reports over the wire
def _wire(msg: SensorReport) -> Envelope:
    return decode(encode(msg, "detector0", 1))   # the real msgpack round trip


def test_a_report_from_the_wire_becomes_a_detection_and_one_from_the_future_is_dropped() -> None:
    sc = scen.load(SMALL)
    node = AgentNode(sc, 0, world="external")
    pose = Pose(sensor_id=0, t_s=1.0, x_m=10.0, y_m=15.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0, source="sim")
    good = SensorReport(sensor_id=0, t_s=0.5, scan=1, sightings=(_aoi(11.0, 16.0, (0.36, 0.0, 0.0, 0.16)),))
    ahead = SensorReport(sensor_id=0, t_s=9.0, scan=2, sightings=(_aoi(11.0, 16.0),))
    out = node.on_tick(Tick(seq=2, t_s=1.0, dt_s=0.5), [("sensor/0/pose", Envelope(pose, "sim", 1)),
                                                        ("sensor/0/observation", _wire(good)),
                                                        ("sensor/0/observation", _wire(ahead))])
    dets = [m for rel, m in out if rel == "sensor/0/detection"]
    assert len(dets) == 1 and dets[0].points == ((11.0, 16.0),) and dets[0].scan == 1
    assert math.isclose(dets[0].sigma_m, 0.6)
    assert node.stats["dropped_future"] == 1 and node.stats["reports"] == 1


def test_a_report_before_the_sensors_own_pose_is_dropped_and_counted() -> None:
    """With no pose there is nothing to screen a report against (its FOV, its frame): it is dropped,
    counted, and the next report after the pose is used."""
    sc = scen.load(SMALL)
    node = AgentNode(sc, 0, world="external")
    rep = SensorReport(sensor_id=0, t_s=0.5, scan=1, sightings=(_aoi(11.0, 16.0),))
    out = node.on_tick(Tick(seq=1, t_s=0.5, dt_s=0.5), [("sensor/0/observation", _wire(rep))])
    assert not [m for rel, m in out if rel == "sensor/0/detection"]
    assert node.stats["dropped_before_pose"] == 1 and node.stats["reports"] == 0
    pose = Pose(sensor_id=0, t_s=1.0, x_m=10.0, y_m=15.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0, source="sim")
    later = msgspec.structs.replace(rep, t_s=1.0, scan=2)
    out = node.on_tick(Tick(seq=2, t_s=1.0, dt_s=0.5), [("sensor/0/pose", Envelope(pose, "sim", 1)),
                                                        ("sensor/0/observation", _wire(later))])
    assert len([m for rel, m in out if rel == "sensor/0/detection"]) == 1
    assert node.stats["dropped_before_pose"] == 1 and node.stats["reports"] == 1


# ----------------------------------------------------------------------------- declared captures
def _track(tid: int, x: float, y: float) -> TrackState:
    cov = tuple(float(v) for v in np.eye(4).ravel())
    return TrackState(track_id=tid, x_m=x, y_m=y, vx_mps=0.0, vy_mps=0.0, cov=cov, status="full", n_sensors=2,
                      n_updates=9, last_update_t_s=0.0, pursuer_id=0)


def _round(node: AgentNode, t: float, seq: int, *extra: tuple[str, Envelope]) -> list:
    pose = Pose(sensor_id=0, t_s=t, x_m=10.0, y_m=15.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0, source="sim")
    a = Assignment(sensor_id=0, t_s=t, mode="pursue", track_id=5, goal_x_m=11.0, goal_y_m=15.0)
    tracks = Tracks(t_s=t, tracks=(_track(5, 11.0, 15.0),))   # 1 m away: inside epsilon = 1.5 m
    inbox = [("sensor/0/pose", Envelope(pose, "sim", 3 * seq)), ("sensor/0/assignment", Envelope(a, "fusion", seq)),
             (keys.TRACKS, Envelope(tracks, "fusion", 1000 + seq)), *extra]
    return node.on_tick(Tick(seq=seq, t_s=t, dt_s=0.5), inbox)


def _claims(out: list) -> list[DeclaredEvent]:
    return [m for rel, m in out if rel == "sensor/0/capture"]


def test_a_ugv_declares_a_capture_after_the_capture_timeframe_only_once() -> None:
    sc = scen.load(SMALL)   # capture radius 1.5 m, timeframe 1 s, dt 0.5 s
    node = AgentNode(sc, 0, world="external")
    got = [_claims(_round(node, 0.5 * k, k)) for k in range(1, 6)]
    assert [len(c) for c in got] == [0, 0, 1, 0, 0]   # near since 0.5 s; declared at 1.5 s; then never again
    c = got[2][0]
    assert (c.kind, c.track_id, c.sensor_id, c.confirmed) == ("capture", 5, 0, False)
    assert math.isclose(c.distance_m, 1.0) and c.t_s == 1.5


def test_a_detector_that_sees_nobody_inside_the_radius_holds_the_declaration() -> None:
    sc = scen.load(SMALL)
    node = AgentNode(sc, 0, world="external")

    def scan(t: float, x: float) -> tuple[str, Envelope]:
        rep = SensorReport(sensor_id=0, t_s=t, scan=int(t * 2), sightings=(_aoi(x, 15.0),))
        return "sensor/0/observation", _wire(rep)

    far = [_claims(_round(node, 0.5 * k, k, scan(0.5 * (k - 1), 14.0))) for k in range(1, 5)]   # target 4 m away
    assert all(not c for c in far)
    near = _claims(_round(node, 2.5, 5, scan(2.0, 11.0)))
    assert len(near) == 1 and near[0].confirmed


def test_in_sim_world_nothing_is_declared() -> None:
    sc = scen.load(SMALL)
    node = AgentNode(sc, 0)
    assert not any(_claims(_round(node, 0.5 * k, k)) for k in range(1, 6))
