"""The bridge against a real PX4: replay of ``px4-offboard-session.tlog`` (tests/data/px4).

The vehicle's side of the recording drives the bridge node; the node's commands are answered
with the results the real PX4 gave to the same commands in the same mode and arming state,
and its PARAM_SET with the PARAM_VALUE PX4 sent for the same setting and encoding
(tests/bridge/recordings.py). The node must pick the PX4 personality from the first
HEARTBEAT, heartbeat as a GCS (type 6: PX4 texts nothing else), address system 1 (never 0),
ask only for the stream intervals PX4 granted, set COM_OBL_RC_ACT bytewise as an INT32, stream
its OFFBOARD setpoints (frame 5, AMSL) at 10 Hz from before its DO_SET_MODE(1, 6, 0) without a
gap near PX4's 1.0 s loss timeout, arm only with the pre-arm bit, take off by arming under the
raised setpoint, never send ArduCopter's GUIDED number or a NAV_TAKEOFF, and hand off when PX4
leaves OFFBOARD (its offboard-loss fallback in the recording).

The recorded companion spent its first 19 s on tests of wrong mode numbers and parameter
reads; the node joins at t 19.0, as a bridge started then would.
"""

from __future__ import annotations

import struct

import pytest

from bridge import events as be
from bridge import node as bn
from bridge.autopilots import PX4_MULTICOPTER
from protocol import autopilots as ap
from protocol.frames import GeoFrame
from protocol.messages import LinkStatus, Plan, Pose
from tests.bridge import recordings as rec

NAME = "px4/px4-offboard-session.tlog"
VEHICLE, COMPANION = (1, 1), (1, 191)
ORIGIN = GeoFrame(35.0, -120.0, 100.0)   # PX4_HOME_LAT/LON/ALT of the recording
JOIN_S, PLAN_S, ALT_M = 19.0, 55.0, 20.0  # the recorded companion's setpoint was 20 m above home
#: what the node reads: heartbeats, SYS_STATUS, positions, home, ACKs, commands, texts, parameters,
#: setpoints, SET_MODE, EXTENDED_SYS_STATE (PX4's other ~390 msg/s are not needed)
TYPES = {0, 1, 11, 22, 23, 30, 33, 75, 76, 77, 86, 242, 245, 253}


@pytest.fixture(scope="module")
def session() -> rec.Session:
    return rec.load(NAME, TYPES)


@pytest.fixture(scope="module")
def replay(session):
    responder = rec.Responder(session, VEHICLE, COMPANION, keys={400: (0,), 176: (0, 1, 2)},
                              prearm_commands=frozenset({400}))
    cfg = bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=ALT_M, retry_base_s=1.0, retry_factor=1.0)
    plan = Plan(sensor_id=0, t_s=1.0, mode="detect", alt_m=ALT_M, waypoints=((40.0, 0.0),))
    replies = rec.param_replies(session, VEHICLE, COMPANION)
    node, acts = rec.replay_node(session, responder, cfg, join_at=JOIN_S, plan_at=PLAN_S, plan=plan,
                                 param_replies=replies)
    return node, acts, responder


def _commands(acts):
    return [(t, a) for t, a in acts if isinstance(a, be.SendCommand)]


def _setpoints(acts):
    return [(t, a) for t, a in acts if isinstance(a, be.SendPositionTarget)]


def test_recording_is_the_measured_session(session) -> None:
    total = sum(session.counts.values())
    assert total == 56_940
    hb = next(m for _, m in session.msgs if rec.src(m) == VEHICLE and m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 12, ap.PX4_HOLD)
    # the flood: ~400 msg/s from the vehicle, unasked, before the companion changed any rate (t < 18)
    recs = rec.frames(rec.raw_bytes(NAME))
    t0 = recs[0][0]
    n = sum(1 for t, _, sysid, compid, _ in recs if (sysid, compid) == VEHICLE and 5.0 <= t - t0 < 15.0)
    assert 380 <= n / 10.0 <= 420


def test_node_picks_px4_and_heartbeats_as_a_gcs(replay) -> None:
    node, acts, _ = replay
    assert node.ap is PX4_MULTICOPTER and node.fatal is None
    # from the first PX4 heartbeat on (before it the bridge cannot know; --autopilot px4 says it at once)
    t_px4 = next(t for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)
                 and a.msg.state == "up")
    hbs = [a for t, a in acts if isinstance(a, be.SendHeartbeat) and t >= t_px4]
    assert len(hbs) > 40 and {a.mav_type for a in hbs} == {6}   # PX4 sends STATUSTEXT only toward type 6
    details = [a.msg.detail for _, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)]
    assert any("PX4 multicopter OFFBOARD armed" in d for d in details)
    # PX4's last refusal text (t 145.4), reassembled from its two chunks, without the trailing tab
    assert node.prearm == ["Arming denied: Resolve system health failures first"]


def test_every_command_is_one_px4_answered(replay) -> None:
    node, acts, responder = replay
    cmds = _commands(acts)
    assert cmds and responder.unanswered == []
    assert all((a.target_system, a.target_component) == (1, 1) for _, a in cmds)   # never system 0
    modes = {a.params[:3] for _, a in cmds if a.command == be.MAV_CMD_DO_SET_MODE}
    assert modes == {(1.0, 6.0, 0.0)}   # OFFBOARD; ArduCopter's (1, 4) is AUTO.MISSION on PX4
    assert not any(a.command == be.MAV_CMD_NAV_TAKEOFF for _, a in cmds)
    assert not any(isinstance(a, (be.SendSetMode, be.SendRequestDataStream)) for _, a in acts)  # ignored by PX4
    streams = [(int(a.params[0]), int(a.params[1])) for _, a in cmds if a.command == be.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert streams == list(PX4_MULTICOPTER.stream_intervals_us)
    granted = [r for _, c, _, r, _ in responder.answered if c == be.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert granted == [0] * len(streams)
    # and exactly the (message, interval) pairs the recorded companion was granted
    rec_ok = {(int(p[0]), int(p[1])) for _, p, _, _, r in responder.recorded(be.MAV_CMD_SET_MESSAGE_INTERVAL) if r == 0}
    assert set(streams) <= rec_ok


def test_com_obl_rc_act_is_set_bytewise(replay) -> None:
    node, acts, _ = replay
    sets = [a for _, a in acts if isinstance(a, be.SendParamSet)]
    assert len(sets) == 1
    (ps,) = sets
    assert (ps.param_id, ps.param_type) == ("COM_OBL_RC_ACT", ap.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", ps.value))[0] == 5   # the int's bytes, not 5.0 cast
    assert node.params_state == "done" and node.params_failed == []   # PX4 echoed it (recorded PARAM_VALUE)


def test_offboard_setpoints_stream_before_the_mode_and_never_lapse(replay, session) -> None:
    node, acts, responder = replay
    sp = _setpoints(acts)
    modes = [t for t, a in _commands(acts) if a.command == be.MAV_CMD_DO_SET_MODE]
    assert sp and modes
    assert modes[0] - sp[0][0] >= PX4_MULTICOPTER.setpoints_before_mode_s - 1e-6
    t_end = max(t for t, _ in sp)
    times = [t for t, _ in sp]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert max(gaps) < 0.25                        # COM_OF_LOSS_T is 1.0 s (measured 1.02 s to failsafe)
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate == pytest.approx(10.0, rel=0.05)   # 10 Hz, as the recorded companion streamed
    assert {(a.frame, a.type_mask) for _, a in sp} == {(5, 0x0DF8)}
    # AMSL: home + 20 m, the recorded companion's own setpoint altitude (119.80)
    rec_alt = next(m.alt for _, m in session.msgs
                   if rec.src(m) == COMPANION and m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT")
    assert all(abs(a.alt_m - rec_alt) < 0.7 for _, a in sp)
    # the stream stopped only when the bridge handed off (PX4's offboard-loss fallback at t 67.2)
    t_yield = next(t for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)
                   and "yielded" in a.msg.detail)
    assert t_end <= t_yield and t_yield - t_end < 0.2
    mode, armed = responder.state_at(t_yield)
    assert ap.px4_mode_name(mode) == "POSCTL" and armed


def test_arming_waits_for_the_prearm_bit_and_takes_off_under_the_setpoint(replay, session) -> None:
    node, acts, responder = replay
    arms = [(t, r) for t, c, _, r, _ in responder.answered if c == be.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms and arms[-1][1] == 0
    health = [(t, m.onboard_control_sensors_health) for t, m in session.msgs
              if rec.src(m) == VEHICLE and m.get_type() == "SYS_STATUS"]
    for t_arm, _ in arms:   # every arm was sent with the pre-arm bit showing (or system_status 3)
        h = [hh for tt, hh in health if tt <= t_arm][-1]
        assert h & be.MAV_SYS_STATUS_PREARM_CHECK, (t_arm, hex(h))
    t_armed = arms[-1][0]
    (mode, _prearm), _ = responder.state_at(t_armed, prearm=True)
    assert ap.px4_mode_name(mode) == "OFFBOARD"
    # no NAV_TAKEOFF: the climb is the armed vehicle going to the setpoint 20 m up; "flying" within 12 s
    poses = [(t, a.msg) for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    t_up = next(t for t, p in poses if t > t_armed and p.alt_m >= ALT_M - 1.0)
    assert t_up - t_armed < 12.0
    first_plan_target = next(t for t, a in _setpoints(acts) if t >= PLAN_S)
    assert first_plan_target == pytest.approx(PLAN_S, abs=0.05)


def test_heights_are_above_home_from_amsl(replay) -> None:
    """Pose heights are AMSL minus the home altitude, not PX4's relative_alt (which wanders with home)."""
    node, acts, _ = replay
    poses = [(t, a.msg) for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    hover = [p.alt_m for t, p in poses if 48.0 <= t <= 54.0]
    assert hover and max(abs(h - ALT_M) for h in hover) < 0.7
