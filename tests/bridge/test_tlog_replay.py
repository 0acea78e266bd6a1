"""Replay of a recorded two-way session with a real ArduCopter SITL (docs/mavlink.md).

Both directions of ``arducopter-guided-session.tlog`` are used:

* the vehicle's messages go into the pure bridge node, which must take the decisions the
  measurements call for (mode from custom_mode, waiting through zero positions and the
  "Arm: Need Position Estimate" refusals, one command in flight, the same position target
  the recorded companion sent, hands off once the vehicle is in LAND);
* the companion's messages go into the simulated autopilot (SITL boot timing), whose
  answers must match the recording's: every ACK result, the base_mode/custom_mode of the
  heartbeats, which streams flow after the SET_MESSAGE_INTERVALs and from when, the
  parameter values, the arming texts, and the flight milestones.
"""

from __future__ import annotations

import math
import os
import statistics
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 before pymavlink is imported

from pymavlink import mavutil  # noqa: E402

from bridge import events as be  # noqa: E402
from bridge import mavlink_io as mio  # noqa: E402
from bridge import node as bn  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from protocol.messages import LinkStatus, Plan, Pose  # noqa: E402
from sim.autopilot import CAPABILITIES, AutopilotConfig, BootTiming, SimAutopilot  # noqa: E402

#: a recording of a real ArduCopter SITL, part of the repository (tests/data/ardupilot/README.md);
#: a missing file is a failure, never a skip
TLOG = Path(__file__).resolve().parents[1] / "data" / "ardupilot" / "arducopter-guided-session.tlog"

#: the recording's EKF origin and home (GPS_GLOBAL_ORIGIN 35.0, -120.0, 0.1 m)
ORIGIN = GeoFrame(35.0, -120.0, 0.1)


@pytest.fixture(scope="module")
def session():
    m = mavutil.mavlink_connection(str(TLOG))
    msgs = list(iter(m.recv_msg, None))
    t0 = msgs[0]._timestamp
    out = [(x._timestamp - t0, x) for x in msgs if x.get_type() != "BAD_DATA"]
    # the vehicle's boot clock at tlog time 0 (its clock starts with the process)
    boot = statistics.median(x.time_boot_ms / 1000.0 - t for t, x in out if x.get_type() == "GLOBAL_POSITION_INT")
    return out, boot


def _vehicle(x) -> bool:
    return x.get_srcSystem() == 1 and x.get_srcComponent() == 1


def _companion(x) -> bool:
    return x.get_srcComponent() == 191


def test_recording_has_the_measured_shape(session) -> None:
    msgs, boot = session
    assert boot == pytest.approx(2.2, abs=0.05)
    cmds = [x for _, x in msgs if _companion(x) and x.get_type() == "COMMAND_LONG"]
    acks = [x for _, x in msgs if _vehicle(x) and x.get_type() == "COMMAND_ACK"]
    set_modes = [x for _, x in msgs if _companion(x) and x.get_type() == "SET_MODE"]
    assert len(cmds) == len(acks) == 49 and len(set_modes) == 5  # one ACK each; none for SET_MODE
    assert all(a.result != be.MAV_RESULT_IN_PROGRESS for a in acks)


# --------------------------------------------------------------------------- the bridge node
def _replay_node(msgs, plan_at: float, plan: Plan) -> tuple[bn.BridgeNode, list[tuple[float, object]]]:
    intervals = tuple((int(x.param1), int(x.param2)) for _, x in msgs
                      if _companion(x) and x.get_type() == "COMMAND_LONG"
                      and x.command == be.MAV_CMD_SET_MESSAGE_INTERVAL)
    cfg = bn.BridgeConfig(sensor_id=1, frame=ORIGIN, altitude_m=10.0, stream_intervals_us=intervals,
                          retry_base_s=1.0, retry_factor=1.0)  # the recorded companion armed at 1 Hz
    node = bn.BridgeNode(cfg, 0.0)
    acts: list[tuple[float, object]] = [(0.0, a) for a in node.on_connected(0.0)]
    planned = False
    for t, x in msgs:
        if not planned and t >= plan_at:
            acts += [(t, a) for a in node.on_plan(plan, t)]
            planned = True
        acts += [(t, a) for a in node.step(t)]
        if _vehicle(x):
            ev = mio.to_event(x)
            if ev is not None:
                acts += [(t, a) for a in node.on_telemetry(ev, t)]
    return node, acts


@pytest.fixture(scope="module")
def node_replay(session):
    msgs, _ = session
    rec_target = next(x for _, x in msgs if x.get_type() == "SET_POSITION_TARGET_GLOBAL_INT")
    x, y = ORIGIN.latlon_e7_to_aoi(rec_target.lat_int, rec_target.lon_int)
    plan = Plan(sensor_id=1, t_s=1.0, mode="detect", alt_m=rec_target.alt, waypoints=((float(x), float(y)),))
    node, acts = _replay_node(msgs, 45.0, plan)
    return node, acts, rec_target, msgs


def test_node_reads_the_mode_from_custom_mode_only(node_replay) -> None:
    node, acts, _, msgs = node_replay
    # boot heartbeat: base_mode 89 (0x08 set) in STABILIZE -- and GUIDED only after 4.075 s
    first = next(x for _, x in msgs if x.get_type() == "HEARTBEAT" and _vehicle(x))
    assert first.base_mode & 0x08 and first.custom_mode == 0
    # the recorded companion put the vehicle in GUIDED early: the node never had to change the mode
    assert not any(isinstance(a, (be.SendSetMode,))
                   or (isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_DO_SET_MODE) for _, a in acts)


def test_node_requests_streams_one_at_a_time_and_matches_every_ack(node_replay) -> None:
    node, acts, _, _ = node_replay
    sent = [int(a.params[0]) for _, a in acts
            if isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_SET_MESSAGE_INTERVAL]
    # the next one only after the ACK of the previous one (a replayed ACK may come late: re-sent)
    assert [m for k, m in enumerate(sent) if k == 0 or sent[k - 1] != m] == [33, 32, 30, 1, 242]
    assert node.streams_state == "done"


def test_node_waits_through_zero_positions_and_for_home(node_replay, session) -> None:
    node, acts, _, msgs = node_replay
    first_fix = next(t for t, x in msgs if x.get_type() == "GLOBAL_POSITION_INT" and x.lat != 0)
    first_home = next(t for t, x in msgs if x.get_type() == "HOME_POSITION")
    poses = [(t, a.msg) for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    assert poses and poses[0][0] >= first_fix - 1e-9  # no pose at Null Island
    arms = [t for t, a in acts if isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms and arms[0] >= first_home - 1e-9
    # between home and the successful arm (boot 41.8 s) the recorded ACKs say FAILED: it keeps trying
    assert len([t for t in arms if first_home <= t < 39.7]) >= 10
    details = [a.msg.detail for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)
               and first_home < t < 39.7]
    assert any("Arm: Need Position Estimate" in d and "refused" in d for d in details)
    assert node.counters.arm_refusals >= 10


def test_node_flies_the_same_target_as_the_recorded_companion(node_replay) -> None:
    node, acts, rec, _ = node_replay
    tg = [(t, a) for t, a in acts if isinstance(a, be.SendPositionTarget)]
    assert tg, "the node never flew"
    t, a = tg[0]
    assert 40.0 < t < 53.5  # airborne after the recorded takeoff
    assert (a.frame, a.type_mask, a.alt_m) == (rec.coordinate_frame, rec.type_mask, rec.alt)
    assert abs(a.lat_e7 - rec.lat_int) <= 1 and abs(a.lon_e7 - rec.lon_int) <= 1
    # re-sent at 2 Hz while flying
    flying = [t for t, _ in tg if t < 100.0]
    assert len(flying) / (flying[-1] - flying[0]) == pytest.approx(2.0, rel=0.1)


def test_node_poses_follow_the_vehicle(node_replay, session) -> None:
    node, acts, _, msgs = node_replay
    poses = [(t, a.msg) for t, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    # at +14 s after the recorded target the vehicle sat at 30.1 N / 20.0 E of home (LOCAL_POSITION_NED)
    t_target = next(t for t, x in msgs if x.get_type() == "SET_POSITION_TARGET_GLOBAL_INT")
    t, p = min(poses, key=lambda tp: abs(tp[0] - (t_target + 14.0)))
    assert (p.x_m, p.y_m, p.alt_m) == pytest.approx((20.0, 30.0, 10.0), abs=0.35)  # 0.3 %: ArduPilot's sphere
    gp = sum(1 for _, x in msgs if x.get_type() == "GLOBAL_POSITION_INT" and x.lat != 0)
    assert len(poses) == gp  # one pose per GLOBAL_POSITION_INT with a fix


def test_node_hands_off_when_the_vehicle_leaves_guided(node_replay) -> None:
    node, acts, _, _ = node_replay
    t_land = 102.67  # NAV_LAND: mode 9, still armed
    after = [a for t, a in acts if t > t_land + 0.01]
    assert not any(isinstance(a, (be.SendPositionTarget, be.SendSetMode, be.SendCommand)) for a in after)
    assert node.yielded
    assert any(isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus) and "yielded" in a.msg.detail for a in after)


# --------------------------------------------------------------------------- the simulated autopilot
@pytest.fixture(scope="module")
def ap_replay(session):
    msgs, boot = session
    ap = SimAutopilot(AutopilotConfig(frame=ORIGIN, timing=BootTiming.sitl()))
    ap.add_link(0)
    answers: list[tuple[float, object, list]] = []  # (t, companion message, what the sim sent for it)
    stream: list[tuple[float, object]] = []        # everything the sim sent, with tlog time
    for t, x in msgs:
        tb = t + boot
        if _companion(x) and x.get_type() != "HEARTBEAT":
            outs = [m for _, m in ap.handle(0, x, tb)]
            answers.append((t, x, outs))
        else:
            outs = [m for _, m in ap.advance(tb)]
        stream += [(t, m) for m in outs]
    return ap, answers, stream, msgs


def _recorded_ack(msgs, t_cmd: float, command: int):
    return next(x for t, x in msgs
                if t >= t_cmd and _vehicle(x) and x.get_type() == "COMMAND_ACK" and x.command == command)


def test_sim_acks_every_command_as_the_recording(ap_replay) -> None:
    ap, answers, _, msgs = ap_replay
    n = 0
    for t, x, outs in answers:
        acks = [m for m in outs if m.get_type() == "COMMAND_ACK"]
        if x.get_type() == "COMMAND_LONG":
            rec = _recorded_ack(msgs, t, x.command)
            assert len(acks) == 1, (t, x)
            assert (acks[0].command, acks[0].result) == (rec.command, rec.result), (t, x.command, x.param1)
            assert (acks[0].target_system, acks[0].target_component) == (1, 191)
            n += 1
        else:
            assert acks == [], x  # SET_MODE, targets, param reads: never ACKed
    assert n == 49


def test_sim_heartbeats_after_mode_changes_as_the_recording(ap_replay) -> None:
    ap, answers, _, msgs = ap_replay
    checked = 0
    for t, x, outs in answers:
        is_mode = x.get_type() == "SET_MODE" or (x.get_type() == "COMMAND_LONG" and x.command in (176, 21))
        if not is_mode:
            continue
        hbs = [m for m in outs if m.get_type() == "HEARTBEAT"]
        rec = [r for tr, r in msgs if t <= tr < t + 0.02 and _vehicle(r) and r.get_type() == "HEARTBEAT"]
        if not rec:  # refused (mode 99): no extra heartbeat in either
            assert not [h for h in hbs if h.custom_mode == 99]
            continue
        assert (hbs[-1].base_mode, hbs[-1].custom_mode) == (rec[0].base_mode, rec[0].custom_mode), t
        checked += 1
    assert checked == 6  # DO_SET_MODE GUIDED, SET_MODE 5/6/0/4, NAV_LAND


def test_sim_base_mode_values(ap_replay) -> None:
    ap, answers, stream, msgs = ap_replay
    sim = {(m.base_mode, m.custom_mode, m.system_status) for _, m in stream if m.get_type() == "HEARTBEAT"}
    rec = {(x.base_mode, x.custom_mode, x.system_status) for _, x in msgs
           if _vehicle(x) and x.get_type() == "HEARTBEAT"}
    assert {b for b, _, _ in sim} == {b for b, _, _ in rec} == {81, 89, 217}
    assert (217, 4, 4) in sim and (217, 9, 4) in sim and (89, 0, 1) in sim  # armed GUIDED/LAND flying; boot
    # every (base_mode, custom_mode) pair the vehicle showed, the sim shows too -- 81 in RTL
    # disarmed included (bit 0x08 follows the position controller, not the mode)
    assert {(b, c) for b, c, _ in sim} >= {(b, c) for b, c, _ in rec}


def _types_between(stream, t0: float, t1: float) -> set[str]:
    return {m.get_type() for t, m in stream if t0 <= t < t1}


STREAMS = {"GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "HOME_POSITION", "LOCAL_POSITION_NED"}


def test_sim_streams_start_when_the_recording_does(ap_replay) -> None:
    ap, _, stream, msgs = ap_replay
    rec = [(t, x) for t, x in msgs if _vehicle(x)]
    for t0, t1 in ((1.1, 7.0), (19.0, 39.0), (42.0, 50.0)):
        assert _types_between(stream, t0, t1) & STREAMS == _types_between(rec, t0, t1) & STREAMS, (t0, t1)
    # nothing streamed before the SET_MESSAGE_INTERVALs
    assert not _types_between(stream, 0.0, 1.0) & STREAMS
    # lat/lon 0 until the GPS fix (boot 10 s)
    first_fix_sim = next(t for t, m in stream if m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0)
    first_fix_rec = next(t for t, x in rec if x.get_type() == "GLOBAL_POSITION_INT" and x.lat != 0)
    assert first_fix_sim == pytest.approx(first_fix_rec, abs=0.3)
    # 5 Hz, as requested (200000 us)
    n = sum(1 for t, m in stream if m.get_type() == "GLOBAL_POSITION_INT" and 50.0 <= t < 90.0)
    assert n / 40.0 == pytest.approx(5.0, abs=0.1)


def test_sim_request_message_answers(ap_replay) -> None:
    ap, answers, _, _ = ap_replay
    by_param = {(int(x.param1)): outs for t, x, outs in answers
                if x.get_type() == "COMMAND_LONG" and x.command == be.MAV_CMD_REQUEST_MESSAGE}
    (av,) = [m for m in by_param[148] if m.get_type() == "AUTOPILOT_VERSION"]
    assert av.flight_sw_version == 0x04070000 and av.capabilities == CAPABILITIES == 0xFBEF & ~0x20
    assert [m.get_type() for m in by_param[242]] == ["COMMAND_ACK"]  # before home: ACCEPTED, nothing sent


def test_sim_arming_texts_as_the_recording(ap_replay) -> None:
    """Every arm attempt gets the recorded severity-2 texts, the same ones in the same order."""
    ap, answers, _, msgs = ap_replay
    n = 0
    for t, x, outs in answers:
        if x.get_type() == "COMMAND_LONG" and x.command == be.MAV_CMD_COMPONENT_ARM_DISARM:
            mine = [m.text for m in outs if m.get_type() == "STATUSTEXT" and m.severity == 2]
            recorded = [r.text for tr, r in msgs
                        if t <= tr < t + 0.05 and _vehicle(r) and r.get_type() == "STATUSTEXT" and r.severity == 2]
            assert mine == recorded, (t, mine, recorded)
            n += 1
    assert n == 35  # 34 refused, then armed


def test_sim_parameters_as_the_recording(ap_replay) -> None:
    ap, answers, _, msgs = ap_replay
    rec = {x.param_id: x for _, x in msgs if _vehicle(x) and x.get_type() == "PARAM_VALUE"}
    n = 0
    for _t, x, outs in answers:
        if x.get_type() != "PARAM_REQUEST_READ":
            continue
        pv = [m for m in outs if m.get_type() == "PARAM_VALUE"]
        if x.param_id not in rec:
            assert pv == []  # unknown name: no reply (measured)
            continue
        (m,) = pv
        r = rec[x.param_id]
        assert (m.param_value, m.param_type, m.param_index) == (r.param_value, r.param_type, 65535), x.param_id
        n += 1
    assert n == 16


def test_sim_flight_milestones_as_the_recording(ap_replay) -> None:
    ap, answers, stream, msgs = ap_replay
    rel = [(t, m.relative_alt / 1000.0) for t, m in stream if m.get_type() == "GLOBAL_POSITION_INT"]
    t_takeoff = next(t for t, x, _ in answers if x.get_type() == "COMMAND_LONG" and x.command == 22 and t > 30)
    for alt, measured in ((0.5, 4.5), (9.0, 9.1)):
        t = next(t for t, a in rel if t > t_takeoff and a > alt) - t_takeoff
        assert t == pytest.approx(measured, abs=1.2), alt
    # one global target, never re-sent: within 1 m by ~8 s, and held there at +14 s
    t_tg, tg = next((t, x) for t, x, _ in answers if x.get_type() == "SET_POSITION_TARGET_GLOBAL_INT")
    tx, ty = ORIGIN.latlon_e7_to_aoi(tg.lat_int, tg.lon_int)
    loc = [(t, m) for t, m in stream if m.get_type() == "LOCAL_POSITION_NED"]
    t1 = next(t for t, m in loc if t > t_tg and math.hypot(m.x - ty, m.y - tx) < 1.0) - t_tg
    assert t1 == pytest.approx(7.6, abs=1.5)
    _, m14 = min(loc, key=lambda tm: abs(tm[0] - t_tg - 14.0))
    assert math.hypot(m14.x - ty, m14.y - tx) < 0.2 and m14.z == pytest.approx(-10.0, abs=0.1)
    # LOCAL_NED (0, 0, -10): the local origin is home
    t_home = next(t for t, x, _ in answers if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    t2 = next(t for t, m in loc if t > t_home and math.hypot(m.x, m.y) < 1.0) - t_home
    assert t2 == pytest.approx(7.8, abs=1.5)
    # LAND at 0.5 m/s below 10 m: touchdown ~20.4 s, disarmed ~3 s later, the mode stays LAND
    t_land = next(t for t, x, _ in answers if x.get_type() == "COMMAND_LONG" and x.command == 21)
    t3 = next(t for t, a in rel if t > t_land and a < 0.1) - t_land
    assert t3 == pytest.approx(20.4, abs=1.0)
    disarmed = next(t for t, m in stream if t > t_land and m.get_type() == "HEARTBEAT" and not m.base_mode & 128)
    assert disarmed - t_land == pytest.approx(23.4, abs=1.5)
    assert ap.mode == 9 and not ap.armed
