"""Fusion without sim's world: a declared capture retires that very track, an escape is declared at an open edge."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from fusion.node import FusionNode, escaped_through, open_edges
from protocol import keys
from protocol import scenario as scen
from protocol.messages import Assignment, DeclaredEvent, Detection, Envelope, Pose, Tick, Tracks, WorldEvent

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small() -> scen.Scenario:
    sc = scen.load(ROOT / "deploy" / "scenarios" / "small.toml")
    raw = copy.deepcopy(sc.raw)
    raw["placement"]["mode"] = "given"    # no X0* optimisation in these unit tests
    return scen.from_dict(raw, "small (given placement)")


def _det(sid: int, t: float, pts: list, sx: float, sy: float, r: float, scan: int) -> Envelope:
    return Envelope(Detection(sensor_id=sid, t_s=t, scan=scan, sensor_x_m=sx, sensor_y_m=sy, fov_radius_m=r,
                              sigma_m=0.5, points=tuple(pts)), f"sensor/{sid}", 100 + scan)


def _pose(sid: int, x: float, y: float) -> tuple[str, Envelope]:
    return (f"sensor/{sid}/pose", Envelope(Pose(sensor_id=sid, t_s=0.0, x_m=x, y_m=y, heading_rad=0.0, alt_m=0.0,
                                                speed_mps=0.0, source="sim"), "sim", sid + 1))


def _run(node: FusionNode, seq: int, t: float, inbox: list) -> list:
    return node.on_tick(Tick(seq=seq, t_s=t, dt_s=0.5), inbox)


def _tracks(out: list) -> tuple:
    return next(m for _, m in out if isinstance(m, Tracks)).tracks


def _a_pursued_track(node: FusionNode, small: scen.Scenario, x0: float, y0: float, vx: float, n: int = 8) -> int:
    """Sensors 0 and 2 see a target from (x0, y0) moving at vx east: a confirmed, full, pursued track."""
    s2 = small.sensor(2)
    _run(node, 0, 0.0, [_pose(0, x0 - 3.0, y0), _pose(1, 10.0, 45.0), _pose(2, x0, y0)])
    rng = np.random.default_rng(3)
    for k in range(n):
        t = 0.5 * k
        x = np.array([x0 + vx * t, y0])
        inbox = [(f"sensor/{i}/detection", _det(i, t, [tuple(x + 0.2 * rng.standard_normal(2))], x0 - 3.0 if i == 0
                                                else x0, y0, 10.0 if i == 0 else s2.fov_radius_m, k))
                 for i in (0, 2)]
        out = _run(node, 1 + k, t + 0.5, inbox)
    (tr,) = _tracks(out)
    assert tr.confirmed and tr.status == "full" and tr.pursuer_id == 0
    return tr.track_id


def test_a_declared_capture_retires_that_track_and_frees_the_pursuer(small) -> None:
    node = FusionNode(small, world="external")
    assert "sensor/*/capture" in node.subscriptions()
    tid = _a_pursued_track(node, small, 20.0, 20.0, 0.0)
    claim = DeclaredEvent(t_s=4.0, kind="capture", track_id=tid, sensor_id=0, x_m=20.0, y_m=20.0, distance_m=1.0,
                          confirmed=True)
    relay = WorldEvent(t_s=4.5, kind="capture", target_id=-1, sensor_id=0)   # the clock's, one round later
    out = _run(node, 20, 4.5, [("sensor/0/capture", Envelope(claim, "sensor/0", 1)),
                               ("world/event", Envelope(relay, "sim", 1))])
    assert _tracks(out) == ()
    a0 = next(m for _, m in out if isinstance(m, Assignment) and m.sensor_id == 0)
    assert a0.mode == "detect"
    assert node.stats["captures_declared"] == 1 and node.stats["captures_matched"] == 1
    # the rho of new tracks counts the target as gone
    assert node.tracker.new_target_density_m2 == pytest.approx((small.targets.count - 1) / node.free_area_m2)


def test_a_capture_claimed_for_another_sensor_or_by_a_uav_is_ignored(small) -> None:
    node = FusionNode(small, world="external")
    tid = _a_pursued_track(node, small, 20.0, 20.0, 0.0)
    bad = [("sensor/1/capture", Envelope(DeclaredEvent(t_s=4.0, kind="capture", track_id=tid, sensor_id=0, x_m=0.0,
                                                       y_m=0.0, distance_m=0.0, confirmed=True), "sensor/1", 1)),
           ("sensor/2/capture", Envelope(DeclaredEvent(t_s=4.0, kind="capture", track_id=tid, sensor_id=2, x_m=0.0,
                                                       y_m=0.0, distance_m=0.0, confirmed=True), "sensor/2", 1))]
    out = _run(node, 20, 4.5, bad)
    assert [t.track_id for t in _tracks(out)] == [tid] and node.stats["captures_declared"] == 0


def test_a_track_leaving_through_the_open_edge_is_declared_escaped_once(small) -> None:
    node = FusionNode(small, world="external")
    assert open_edges(small) == {"west", "east"}   # entry west, exit far: north and south are walls
    tid = _a_pursued_track(node, small, 55.0, 30.0, 1.0)   # heading east, out at x = 60
    escapes = []
    for k in range(8, 30):   # coasting: nobody sees it any more; its estimate keeps going east
        out = _run(node, 1 + k, 0.5 * k + 0.5, [])
        escapes += [m for rel, m in out if rel == keys.ESCAPE]
        if not _tracks(out):
            break
    assert len(escapes) == 1
    e = escapes[0]
    assert (e.kind, e.track_id, e.sensor_id) == ("escape", tid, -1) and e.x_m > small.aoi.size_m
    assert node.stats["escapes_declared"] == 1


def test_in_sim_world_fusion_declares_nothing(small) -> None:
    node = FusionNode(small)
    assert "sensor/*/capture" not in node.subscriptions()
    _a_pursued_track(node, small, 55.0, 30.0, 1.0)
    for k in range(8, 30):
        out = _run(node, 1 + k, 0.5 * k + 0.5, [])
        assert not [m for rel, m in out if rel == keys.ESCAPE]


def test_escape_needs_an_open_edge_a_margin_and_outward_motion() -> None:
    L, east = 60.0, frozenset({"east"})
    assert escaped_through(60.5, 30.0, 0.2, 0.0, L, east) == "east"
    assert escaped_through(60.5, 30.0, 0.2, 0.0, L, east, margin_m=1.0) is None   # within a std of the edge
    assert escaped_through(60.5, 30.0, -0.2, 0.0, L, east) is None                # coming in
    assert escaped_through(-1.0, 30.0, -0.2, 0.0, L, east) is None                # west is closed here
    assert escaped_through(61.0, 61.0, 0.2, 0.2, L, frozenset({"north"})) == "north"
