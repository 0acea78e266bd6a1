"""The fusion node with track existence: scans from Detection messages (with and without points),
existence and confirmation on the wire, pursuit of confirmed fully observed tracks only."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fusion.assignment import pursuit_candidates
from fusion.base import Track
from fusion.node import FusionNode
from fusion.tracker import free_area_m2
from protocol import scenario as scen
from protocol.messages import (
    Assignment,
    Detection,
    Envelope,
    Pose,
    Tick,
    Tracks,
    TrackState,
    WireError,
    decode,
    encode,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small():
    sc = scen.load(ROOT / "deploy" / "scenarios" / "small.toml")
    raw = copy.deepcopy(sc.raw)
    raw["placement"]["mode"] = "given"    # no X0* optimisation in these unit tests
    return scen.from_dict(raw, "small (given placement)")


def _det(sid, t, pts, sx, sy, r=10.0, scan=0):
    return Envelope(Detection(sensor_id=sid, t_s=t, scan=scan, sensor_x_m=sx, sensor_y_m=sy, fov_radius_m=r,
                              sigma_m=0.5, points=tuple(pts)), f"sensor-{sid}", scan + 1)


def _run(node, seq, t, inbox):
    out = node.on_tick(Tick(seq=seq, t_s=t, dt_s=0.5), inbox)
    tracks = [m for k, m in out if isinstance(m, Tracks)]
    assigns = {m.sensor_id: m for k, m in out if isinstance(m, Assignment)}
    return tracks[0].tracks if tracks else (), assigns


def _poses(node, small):
    return [(f"sensor/{s.id}/pose", Envelope(Pose(sensor_id=s.id, t_s=0.0, x_m=s.x_m, y_m=s.y_m, heading_rad=0.0,
                                                  alt_m=0.0, speed_mps=0.0, source="sim"), "sim", s.id))
            for s in small.sensors]


def test_empty_scans_kill_a_clutter_track(small):
    """A single false alarm seen by sensor 0, then sensor 0 keeps looking and sees nothing: the track is
    tentative with the scenario's initial existence, loses existence at each empty scan, is deleted by
    the SPRT after 3 scans, and is never pursued."""
    node = FusionNode(small)
    s0 = small.sensor(0)
    _run(node, 0, 0.0, _poses(node, small))       # deployment round
    pt = (s0.x_m + 3.0, s0.y_m + 2.0)
    tracks, _ = _run(node, 1, 0.5, [("sensor/0/detection", _det(0, 0.0, [pt], s0.x_m, s0.y_m))])
    (tr,) = tracks
    assert not tr.confirmed and tr.status == "partial"
    lam = small.sensing.clutter_rate / (math.pi * s0.fov_radius_m**2)
    rho = small.targets.count / free_area_m2(small)
    r0 = 1 / (1 + lam / (small.sensing.p_d * rho))
    assert tr.existence == pytest.approx(r0, rel=1e-2)     # predicted 0.5 s (survival)
    seen = [tr.existence]
    for n in range(1, 4):
        tracks, assigns = _run(node, 1 + n, 0.5 + 0.5 * n,
                               [("sensor/0/detection", _det(0, 0.5 * n, [], s0.x_m, s0.y_m, scan=n))])
        assert all(a.mode != "pursue" for a in assigns.values())
        if tracks:
            seen.append(tracks[0].existence)
    assert tracks == () and len(seen) == 3 and seen[0] > seen[1] > seen[2]
    assert node.stats["scans"] == 4


def test_a_scan_elsewhere_does_not_touch_the_track(small):
    node = FusionNode(small)
    s0, s1 = small.sensor(0), small.sensor(1)
    _run(node, 0, 0.0, _poses(node, small))
    (tr,) = _run(node, 1, 0.5, [("sensor/0/detection", _det(0, 0.0, [(s0.x_m, s0.y_m)], s0.x_m, s0.y_m))])[0]
    far = [("sensor/1/detection", _det(1, 0.5 * n, [], s1.x_m, s1.y_m, scan=n)) for n in (1,)]
    assert math.hypot(s0.x_m - s1.x_m, s0.y_m - s1.y_m) > 2 * s1.fov_radius_m
    (tr2,) = _run(node, 2, 1.0, far)[0]
    # only survival over 0.5 s: r <- r exp(-dt / T), T = L / mean target speed
    T = small.aoi.size_m / (0.5 * (small.targets.v_min_mps + small.targets.v_max_mps))
    assert tr2.existence == pytest.approx(tr.existence * math.exp(-0.5 / T), rel=1e-9)


@pytest.mark.parametrize(("strategy", "first_pursuit"), [("paper", 3), ("paper-memory-full-only", 3),
                                                       ("paper-memory", 1)])
def test_pursuit_waits_for_confirmation_and_k_sensors(small, strategy, first_pursuit):
    """A target seen by sensor 0 then by sensors 0 and 2 (k = 2): it becomes full at the first
    two-sensor scan (n = 3), is confirmed by then, and under the paper's rule only then gets a
    pursuer; with the pursuit of confirmed partial tracks (fusion.assignment.assign_tiered, the
    default) it gets one at its confirmation (n = 1), still partial."""
    node = FusionNode(small, strategy)
    s0, s2 = small.sensor(0), small.sensor(2)
    _run(node, 0, 0.0, _poses(node, small))
    x = np.array([s0.x_m + 2.0, s0.y_m + 1.0])
    rng = np.random.default_rng(1)
    pursued_at = None
    for n in range(8):
        t = 0.5 * n
        p = tuple(x + 0.3 * rng.standard_normal(2))
        inbox = [("sensor/0/detection", _det(0, t, [p], s0.x_m, s0.y_m, scan=n))]
        if n >= 3:
            inbox.append(("sensor/2/detection", _det(2, t, [tuple(x + 0.3 * rng.standard_normal(2))],
                                                     x[0], x[1], r=s2.fov_radius_m, scan=n)))
        tracks, assigns = _run(node, 1 + n, t + 0.5, inbox)
        (tr,) = tracks
        if n == 0:
            assert not tr.confirmed
        if n >= 1:
            assert tr.confirmed
        assert tr.status == ("full" if n >= 3 else "partial")
        pursuing = [a for a in assigns.values() if a.mode == "pursue"]
        if pursuing:
            pursued_at = pursued_at if pursued_at is not None else n
            assert tr.pursuer_id == pursuing[0].sensor_id and small.sensor(tr.pursuer_id).is_ugv
    assert pursued_at == first_pursuit


def test_pursuit_candidates_need_confirmed_and_full():
    def tr(tid, status, confirmed):
        return Track(tid, np.zeros(4), np.eye(4), 0.0, 0.0, 0.0, 2, frozenset({1, 2}), status, confirmed=confirmed)

    tracks = [tr(1, "full", True), tr(2, "full", False), tr(3, "partial", True), tr(4, "partial", False)]
    assert [t.track_id for t in pursuit_candidates(tracks)] == [1]


def test_track_state_wire_fields():
    cov = tuple(float(v) for v in np.eye(4).ravel())
    ts = TrackState(4, 1.0, 2.0, 0.1, 0.2, cov, "full", 2, 5, 3.0, -1, existence=0.25, confirmed=False)
    env = decode(encode(Tracks(t_s=3.0, tracks=(ts,)), "fusion", 1))
    (back,) = env.msg.tracks
    assert (back.existence, back.confirmed) == (0.25, False)
    assert TrackState(4, 1.0, 2.0, 0.1, 0.2, cov, "full", 2, 5, 3.0, -1).existence == 1.0   # the defaults
    raw = msgpack.unpackb(encode(Tracks(t_s=3.0, tracks=(ts,)), "fusion", 1))
    for bad in (1.5, -0.1, float("nan"), "high"):
        r = copy.deepcopy(raw)
        r["tracks"][0]["existence"] = bad
        with pytest.raises(WireError):
            decode(msgpack.packb(r))
    r = copy.deepcopy(raw)
    r["tracks"][0]["confirmed"] = 1
    with pytest.raises(WireError):
        decode(msgpack.packb(r))
