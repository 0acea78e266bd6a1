"""The bridge against a real ArduRover: replay of ``ardurover-guided-session.tlog`` (tests/data/ardurover).

The vehicle's side of the recording drives the bridge node (its heartbeats, positions,
texts at their recorded times); the node's commands are answered with the results the real
rover gave to the same commands in the same mode (tests/bridge/recordings.py). The node
must pick ArduRover from the first HEARTBEAT, send only what the rover accepted (GUIDED 15,
the stream intervals it granted, DO_CHANGE_SPEED in GUIDED, targets with the acceleration
bits masked, no NAV_TAKEOFF), and drive the recorded four-waypoint path with a look-ahead
target that is never within the rover's braking distance on a straight stretch.

The recorded companion armed the rover in HOLD at t 21.5 to measure that case; a bridge
yields to a vehicle armed in a mode it did not choose, so the node joins at t 24.4, after
that disarm, as a bridge started then would.
"""

from __future__ import annotations

import math

import pytest

from bridge import events as be
from bridge import lookahead as la
from bridge import node as bn
from bridge.autopilots import ARDUROVER
from protocol.frames import GeoFrame
from protocol.messages import LinkStatus, Plan, Pose
from tests.bridge import recordings as rec

NAME = "ardurover/ardurover-guided-session.tlog"
VEHICLE, COMPANION = (1, 1), (1, 191)
ORIGIN = GeoFrame(35.0, -120.0, 0.1)   # the boot point = EKF origin (GPS_GLOBAL_ORIGIN)
JOIN_S, PLAN_S = 24.4, 49.3            # after the recorded HOLD-arm test; when the recorded path began
BRAKE_M = 3.0 ** 2 / (2 * 0.58)         # 7.76 m: braking distance at WP_SPEED 3 (measured ~7.8 m)


@pytest.fixture(scope="module")
def session() -> rec.Session:
    return rec.load(NAME)


def _path(session: rec.Session) -> tuple[tuple[float, float], ...]:
    """The recorded companion's four targets (the 0x0DF8 ones from t 49.3, and the LOCAL_NED one), AOI."""
    wps: list[tuple[float, float]] = []
    for t, m in session.msgs:
        if rec.src(m) != COMPANION or not 49.0 < t < 100.0:
            continue
        if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and m.type_mask == 0x0DF8:
            x, y = ORIGIN.latlon_e7_to_aoi(m.lat_int, m.lon_int)
            wps.append((float(x), float(y)))
        elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            wps.append((float(m.y), float(m.x)))  # NED north/east -> AOI east/north (origin = EKF origin)
    return tuple(wps)


@pytest.fixture(scope="module")
def replay(session):
    responder = rec.Responder(session, VEHICLE, COMPANION, keys={178: (0,), 400: (0,)})
    cfg = bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=0.0, platform="ugv", drive_speed_mps=3.0,
                          retry_base_s=1.0, retry_factor=1.0)   # the recorded companion armed at 1 Hz
    path = _path(session)
    plan = Plan(sensor_id=0, t_s=1.0, mode="detect", alt_m=0.0, waypoints=path)
    node, acts = rec.replay_node(session, responder, cfg, join_at=JOIN_S, plan_at=PLAN_S, plan=plan)
    return node, acts, responder, path


def _commands(acts):
    return [(t, a) for t, a in acts if isinstance(a, be.SendCommand)]


def _targets(acts):
    return [(t, a) for t, a in acts if isinstance(a, be.SendPositionTarget)]


def _poses(session):
    out = []
    for t, m in session.msgs:
        if rec.src(m) == VEHICLE and m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0:
            x, y = ORIGIN.latlon_e7_to_aoi(m.lat, m.lon)
            out.append((t, float(x), float(y), math.hypot(m.vx, m.vy) / 100.0))
    return out


def test_recording_is_the_measured_session(session) -> None:
    hb = next(m for _, m in session.msgs if rec.src(m) == VEHICLE and m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (10, 3)
    assert len(session.msgs) == 8623
    path = _path(session)
    assert len(path) == 4
    # the measured legs: 30.0 m north, then 51, 78 and 96 degree turns (0.5 % of ArduPilot's flat earth)
    pts = [(0.0, 0.0), *path]
    turns = [math.degrees(la.turn_angle(pts[k - 1], pts[k], pts[k + 1])) for k in range(1, 4)]
    assert turns == pytest.approx([51.0, 78.0, 96.0], abs=1.5)


def test_node_picks_arduover_from_the_heartbeat(replay) -> None:
    node, acts, _, _ = replay
    assert node.ap is ARDUROVER and node.fatal is None
    hbs = [a for _, a in acts if isinstance(a, be.SendHeartbeat)]
    assert hbs and {a.mav_type for a in hbs} == {18}   # a companion: ONBOARD_CONTROLLER toward ArduPilot
    details = [a.msg.detail for _, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)]
    assert any("ArduRover GUIDED armed" in d for d in details)
    texts = [x[2] for x in node.texts]
    assert not any(t.endswith("firs") or t.startswith("t\t") for t in texts)


def test_every_command_is_one_the_rover_answered(replay) -> None:
    node, acts, responder, _ = replay
    cmds = _commands(acts)
    assert cmds and responder.unanswered == []   # each one was sent to the real rover in the same state
    assert all(a.target_system == 1 and a.target_component == 1 for _, a in cmds)   # never system 0
    modes = {a.params[:2] for _, a in cmds if a.command == be.MAV_CMD_DO_SET_MODE}
    assert modes == {(1.0, 15.0)}    # GUIDED is 15 on a rover; ArduCopter's 4 would be HOLD
    assert not any(a.command == be.MAV_CMD_NAV_TAKEOFF for _, a in cmds)   # UNSUPPORTED on a rover
    streams = [(int(a.params[0]), int(a.params[1])) for _, a in cmds if a.command == be.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert streams == list(ARDUROVER.stream_intervals_us)
    ok = {(c, p[:2]) for _, c, p, r, _ in responder.answered if r == 0}
    assert all((c, tuple(p[:2])) in ok for c, p in [(be.MAV_CMD_SET_MESSAGE_INTERVAL, s) for s in streams])


def test_speed_is_set_in_guided_before_the_first_target(replay) -> None:
    node, acts, responder, _ = replay
    speed = [(t, a) for t, a in _commands(acts) if a.command == be.MAV_CMD_DO_CHANGE_SPEED]
    assert len(speed) == 1 and speed[0][1].params[:3] == (1.0, 3.0, -1.0)
    t_speed = speed[0][0]
    mode, armed = responder.state_at(t_speed)
    assert (mode, armed) == (15, True)   # in HOLD it is FAILED (measured); in GUIDED accepted
    assert [r for t, c, _, r, _ in responder.answered if c == be.MAV_CMD_DO_CHANGE_SPEED] == [0]
    assert all(t > t_speed for t, _ in _targets(acts))


def test_arming_waits_through_the_refusals(replay) -> None:
    node, acts, responder, _ = replay
    arms = [(t, r) for t, c, _, r, _ in responder.answered if c == be.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arms) >= 10 and all(r == 4 for _, r in arms)   # "Arm: AHRS: not using configured AHRS type"
    details = [a.msg.detail for _, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)]
    assert any("Arm: AHRS: not using configured AHRS type" in d for d in details)


def test_targets_mask_acceleration_and_stay_on_the_channel(replay) -> None:
    node, acts, _, path = replay
    tg = _targets(acts)
    assert tg and all(PLAN_S - 0.1 <= t for t, _ in tg)
    # the type mask the rover accepted (0x0DF8), never the dropped ones (bits 6 and 7 both clear)
    assert {(a.type_mask, a.frame) for _, a in tg} == {(0x0DF8, 6)}
    assert all(a.type_mask & 0xC0 for _, a in tg)
    start = (0.0, 0.0)
    full = [start, *path]
    for _, a in tg:   # every target lies on the planned channel
        x, y = ORIGIN.latlon_e7_to_aoi(a.lat_e7, a.lon_e7)
        s = la.project(full, (float(x), float(y)))
        px, py = la.point_at(full, s)
        assert math.hypot(px - float(x), py - float(y)) < 0.05
    x, y = ORIGIN.latlon_e7_to_aoi(tg[-1][1].lat_e7, tg[-1][1].lon_e7)
    assert (float(x), float(y)) == pytest.approx(path[-1], abs=0.05)   # and it ends at the channel's end
    assert node.counters.waypoints_reached == 4


def _target_at(tg, t):
    last = None
    for tt, a in tg:
        if tt > t:
            break
        last = a
    return last


def test_the_next_target_comes_before_the_rover_would_brake(replay, session) -> None:
    node, acts, _, path = replay
    tg = _targets(acts)
    poses = [p for p in _poses(session) if PLAN_S <= p[0] <= 60.8]   # leg 1, until the recorded switch
    # the first target: the look-ahead (braking + 0.5 s reaction at 3 m/s: 9.26 m) along leg 1
    x, y = ORIGIN.latlon_e7_to_aoi(tg[0][1].lat_e7, tg[0][1].lon_e7)
    assert (float(x), float(y)) == pytest.approx((0.0, la.lookahead_m(3.0, 0.58, 0.5)), abs=0.3)
    # on the straight leg, the node's target never comes within the braking distance of the rover
    for t, px, py, _v in poses:
        if py > path[0][1] - la.lookahead_m(3.0, 0.58, 0.5):
            break
        a = _target_at(tg, t)
        tx, ty = ORIGIN.latlon_e7_to_aoi(a.lat_e7, a.lon_e7)
        assert math.hypot(float(tx) - px, float(ty) - py) >= BRAKE_M, t
    # where the recorded rover began to brake for the recorded corner target (7.8 m to go), the
    # node's target had already rounded that 51-degree corner and lay beyond the braking distance
    t_brake, bx, by, _ = next(p for p in poses if math.hypot(path[0][0] - p[1], path[0][1] - p[2]) <= 7.8)
    a = _target_at(tg, t_brake)
    tx, ty = (float(v) for v in ORIGIN.latlon_e7_to_aoi(a.lat_e7, a.lon_e7))
    full = [(0.0, 0.0), *path]
    assert la.project(full, (tx, ty)) > la.path_lengths(full)[1]   # past the corner
    assert math.hypot(tx - bx, ty - by) >= BRAKE_M
    # within the 1 m corridor (computed from the pose before this one: 0.1 m of slack)
    assert la.chord_deviation(full, (bx, by), la.project(full, (bx, by)), la.project(full, (tx, ty))) <= 1.1


def test_pivot_corners_hold_the_target_at_the_corner(replay, session) -> None:
    """78 and 96 degree turns: the chord would cut more than the corridor, so the target waits there."""
    node, acts, _, path = replay
    full = [(0.0, 0.0), *path]
    cum = la.path_lengths(full)
    ss = []
    for _, a in _targets(acts):
        x, y = ORIGIN.latlon_e7_to_aoi(a.lat_e7, a.lon_e7)
        ss.append(la.project(full, (float(x), float(y))))
    assert ss == sorted(ss)   # progress only goes forward
    for k in (2, 3):
        assert any(abs(s - cum[k]) < 0.8 for s in ss), k   # a target at (or just round) the corner


def test_poses_are_published_for_every_fix(replay, session) -> None:
    node, acts, _, _ = replay
    poses = [a.msg for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    t_hb = next(t for t, m in session.msgs if t >= JOIN_S and rec.src(m) == VEHICLE and m.get_type() == "HEARTBEAT")
    n = sum(1 for t, _, _, _ in _poses(session) if t >= t_hb)   # from the first heartbeat: the vehicle is known
    assert len(poses) == n and all(p.source == "mavlink" for p in poses)
