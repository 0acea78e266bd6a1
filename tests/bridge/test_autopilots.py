"""The personalities' tables against the recordings, the look-ahead against hand-worked cases,
and the node's choices per personality on synthetic telemetry (docs/autopilots.md).

Every number a personality declares that a recording shows is read from the recording here
(decoded with pymavlink), not copied: mode numbers, HEARTBEAT identities, the type mask a
rover accepts, NAV_TAKEOFF's fate, PX4's mode bytes and parameter encoding, the pre-arm bit.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge import events as be  # noqa: E402
from bridge import lookahead as la  # noqa: E402
from bridge import mavlink_io as mio  # noqa: E402
from bridge import node as bn  # noqa: E402
from bridge.autopilots import ARDUCOPTER, ARDUROVER, PERSONALITIES, PX4_MULTICOPTER, detect  # noqa: E402
from protocol import ardupilot as ac  # noqa: E402
from protocol import autopilots as ap  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from protocol.messages import LinkStatus, Plan  # noqa: E402
from tests.bridge import recordings as rec  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"
ORIGIN = GeoFrame(35.0, -120.0, 100.0)


@pytest.fixture(scope="module")
def rover() -> rec.Session:
    return rec.load("ardurover/ardurover-guided-session.tlog")


@pytest.fixture(scope="module")
def px4() -> rec.Session:
    return rec.load("px4/px4-offboard-session.tlog", {0, 1, 22, 23, 76, 77, 86, 253})


@pytest.fixture(scope="module")
def px4_mavsdk() -> rec.Session:
    return rec.load("px4/px4-mavsdk-session.tlog", {0, 76, 77, 84, 86})


@pytest.fixture(scope="module")
def px4_two() -> rec.Session:
    return rec.load("px4/px4-two-instances-gcs.tlog", {0})


def _after(session, t, vehicle, mtype, within=1.5):
    return [m for tt, m in session.msgs if t < tt <= t + within and rec.src(m) == vehicle and m.get_type() == mtype]


# --------------------------------------------------------------------------- the numbers vs pymavlink
def test_numbers_match_pymavlink() -> None:
    assert ap.MAV_AUTOPILOT_ARDUPILOTMEGA == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert ap.MAV_AUTOPILOT_PX4 == mavlink.MAV_AUTOPILOT_PX4
    assert ap.MAV_TYPE_GROUND_ROVER == mavlink.MAV_TYPE_GROUND_ROVER
    assert ap.MAV_TYPE_QUADROTOR == mavlink.MAV_TYPE_QUADROTOR
    assert ap.MAV_PARAM_TYPE_INT32 == mavlink.MAV_PARAM_TYPE_INT32
    assert ap.MAV_PARAM_TYPE_REAL32 == mavlink.MAV_PARAM_TYPE_REAL32
    assert be.MAV_CMD_DO_CHANGE_SPEED == mavlink.MAV_CMD_DO_CHANGE_SPEED
    assert be.MAV_SYS_STATUS_PREARM_CHECK == mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert PX4_MULTICOPTER.heartbeat_type == mavlink.MAV_TYPE_GCS
    assert ARDUROVER.heartbeat_type == ARDUCOPTER.heartbeat_type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert PX4_MULTICOPTER.target_frame == mavlink.MAV_FRAME_GLOBAL_INT
    assert ARDUROVER.target_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    for name, num in (("MANUAL", 0), ("HOLD", 4), ("RTL", 11), ("GUIDED", 15), ("INITIALISING", 16)):
        assert mavlink.enums["ROVER_MODE"][num].name.replace("INITIALIZING", "INITIALISING") == f"ROVER_MODE_{name}"
        assert ap.ROVER_MODES[num] == name


def test_each_personality_is_declared_once_and_complete() -> None:
    names = [p.name for p in PERSONALITIES]
    assert len(set(names)) == len(names) == 3
    for p in PERSONALITIES:
        assert p.takeoff in ("nav_takeoff_relative", "arm_in_offboard", "none")
        assert p.go_to in ("position_target", "offboard_stream")
        assert p.stream_intervals_us and p.mode_command[1] >= 0
        assert (p.platform == "ugv") == (p.driving is not None)
    # no two personalities claim the same (autopilot, type)
    claims = [(p.autopilot, t) for p in PERSONALITIES for t in p.mav_types]
    assert len(claims) == len(set(claims))


def test_default_endpoints() -> None:
    assert ARDUCOPTER.default_master(2) == "tcp:127.0.0.1:5780" == f"tcp:127.0.0.1:{ac.sitl_port(2)}"
    assert ARDUROVER.default_master(0) == "tcp:127.0.0.1:5760"
    # PX4 instance i sends from 14580 + i to 14540 + i: the companion binds 14540 + i
    assert PX4_MULTICOPTER.default_master(1) == "udpin:127.0.0.1:14541"
    assert (ap.px4_sysid(1), ap.PX4_ONBOARD_REMOTE_BASE_PORT + 1) == (2, 14581)


# --------------------------------------------------------------------------- ArduRover vs its recording
def test_rover_identity_and_modes_from_the_recording(rover) -> None:
    V, C = (1, 1), (1, 191)
    hb = [m for _, m in rover.msgs if rec.src(m) == V and m.get_type() == "HEARTBEAT"]
    assert detect(hb[0].autopilot, hb[0].type) is ARDUROVER
    assert detect(hb[0].autopilot, hb[0].type, "px4") is None
    assert {m.custom_mode for m in hb} <= set(ap.ROVER_MODES)
    # what DO_SET_MODE(1, 15) led to: custom_mode 15, the personality's guided mode
    for t, m in rover.msgs:
        if rec.src(m) == C and m.get_type() == "COMMAND_LONG" and m.command == 176 and m.param2 == 15:
            ack = _after(rover, t, V, "COMMAND_ACK", 0.1)[0]
            if ack.result == 0:
                shown = _after(rover, t, V, "HEARTBEAT", 0.1)[0]
                assert shown.custom_mode == ARDUROVER.guided_mode == 15
                assert ARDUROVER.mode_command[:2] == (1.0, float(shown.custom_mode))
                break
    else:
        pytest.fail("no accepted DO_SET_MODE GUIDED in the recording")


def test_rover_takeoff_and_type_mask_from_the_recording(rover) -> None:
    V, C = (1, 1), (1, 191)
    takeoffs = [(t, m) for t, m in rover.msgs if rec.src(m) == C and m.get_type() == "COMMAND_LONG"
                and m.command == 22]
    assert takeoffs and all(_after(rover, t, V, "COMMAND_ACK", 0.1)[0].result == 3 for t, _ in takeoffs)
    assert ARDUROVER.takeoff == "none"
    # a target without bit 6 or 7 is dropped with a text; the personality's mask is one that drove
    dropped, kept = set(), set()
    for t, m in rover.msgs:
        if rec.src(m) == C and m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and t < 48.0:
            texts = "".join(x.text for x in _after(rover, t, V, "STATUSTEXT", 0.5))
            (dropped if "ACC_IGNORE" in texts else kept).add(m.type_mask)
    assert dropped == {0x0C38, 0x0D38} and all(not (k & 0xC0) for k in dropped)
    accepted = {m.type_mask for _, m in rover.msgs if rec.src(m) == V and m.get_type() == "POSITION_TARGET_GLOBAL_INT"}
    assert ARDUROVER.target_type_mask & 0xC0 and ARDUROVER.target_type_mask in kept | {0x0DF8}
    assert accepted  # the rover echoes the target it holds


def test_rover_speed_lost_on_guided_entry_is_declared(rover) -> None:
    V, C = (1, 1), (1, 191)
    res = {}
    for t, m in rover.msgs:
        if rec.src(m) == C and m.get_type() == "COMMAND_LONG" and m.command == 178:
            res[round(t)] = _after(rover, t, V, "COMMAND_ACK", 0.1)[0].result
    assert res[16] == 4 and res[73] == 0   # refused in HOLD, accepted in GUIDED (measured)
    assert ARDUROVER.speed_after_guided and not ARDUCOPTER.speed_after_guided


def test_rover_braking_distance_matches_the_recording(rover) -> None:
    """The look-ahead's inputs: leg 1 cruises at ~3 m/s and brakes about 8 m before its target."""
    V = (1, 1)
    frame = GeoFrame(35.0, -120.0, 0.1)
    pos = []
    for t, m in rover.msgs:
        if rec.src(m) == V and m.get_type() == "GLOBAL_POSITION_INT" and 49.3 <= t <= 60.8:
            x, y = frame.latlon_e7_to_aoi(m.lat, m.lon)
            pos.append((t, float(y), math.hypot(m.vx, m.vy) / 100.0))
    vmax = max(v for _, _, v in pos)
    assert vmax == pytest.approx(ARDUROVER.driving.cruise_mps, abs=0.05)
    # braking starts where speed first falls below 97 % of the cruise after reaching it
    t_peak = next(t for t, _, v in pos if v >= 0.97 * vmax)
    y_brake = next(y for t, y, v in pos if t > t_peak + 1.0 and v < 0.97 * vmax)
    to_go = 29.85 - y_brake
    d = ARDUROVER.driving
    assert to_go == pytest.approx(d.cruise_mps ** 2 / (2 * d.brake_mps2), abs=1.0)


def test_rover_under_mavsdk_guided_is_15_and_reposition_needs_no_mode() -> None:
    """MAVSDK's goto_location on the rover: DO_SET_MODE(129, 15) -> custom_mode 15, then DO_REPOSITION."""
    s = rec.load("ardurover/ardurover-mavsdk-session.tlog", {0, 75, 76, 77})
    G, V = (245, 190), (1, 1)
    hb = next(m for _, m in s.msgs if rec.src(m) == V and m.get_type() == "HEARTBEAT")
    assert detect(hb.autopilot, hb.type) is ARDUROVER
    t_mode = next(t for t, m in s.msgs if rec.src(m) == G and m.get_type() == "COMMAND_LONG" and m.command == 176
                  and m.param2 == 15)
    shown = [m.custom_mode for m in _after(s, t_mode, V, "HEARTBEAT", 0.1)]
    assert shown and shown[0] == ARDUROVER.guided_mode
    repos = [m for _, m in s.msgs if rec.src(m) == G and m.get_type() == "COMMAND_INT" and m.command == 192]
    assert len(repos) == 2 and all(m.param2 == 1 for m in repos)


# --------------------------------------------------------------------------- PX4 vs its recordings
def test_px4_identity_and_mode_bytes_from_the_recording(px4) -> None:
    V, C = (1, 1), (1, 191)
    hb = [m for _, m in px4.msgs if rec.src(m) == V and m.get_type() == "HEARTBEAT"]
    assert detect(hb[0].autopilot, hb[0].type) is PX4_MULTICOPTER
    assert detect(hb[0].autopilot, hb[0].type, "ardupilot") is None
    assert all(ap.px4_mode_name(m.custom_mode) in ("AUTO.LOITER", "AUTO.MISSION", "AUTO.TAKEOFF", "AUTO.LAND",
                                                   "OFFBOARD", "POSCTL") for m in hb)
    seen = {}
    for t, m in px4.msgs:
        if (rec.src(m) == C and m.get_type() == "COMMAND_LONG" and m.command == 176 and m.target_system == 1
                and m.param1 == 1):
            acks = _after(px4, t, V, "COMMAND_ACK", 0.1)
            nxt = [x.custom_mode for x in _after(px4, t, V, "HEARTBEAT", 1.1)]   # 1 Hz, never early
            if acks and acks[0].result == 0 and nxt:
                seen.setdefault((m.param2, m.param3), nxt[-1])
    # DO_SET_MODE(1, 6, 0) -> OFFBOARD 0x00060000; ArduCopter's GUIDED (1, 4, 0) -> AUTO.MISSION
    assert seen[(6.0, 0.0)] == PX4_MULTICOPTER.guided_mode == ap.PX4_OFFBOARD == 0x00060000
    assert PX4_MULTICOPTER.mode_command == (1.0, 6.0, 0.0)
    assert ap.px4_mode_name(seen[(4.0, 0.0)]) == "AUTO.MISSION"
    assert seen[(4.0, 3.0)] == ap.PX4_HOLD


def test_px4_commands_to_system_0_get_no_ack(px4) -> None:
    V, C = (1, 1), (1, 191)
    zero = [(t, m) for t, m in px4.msgs if rec.src(m) == C and m.get_type() == "COMMAND_LONG"
            and m.target_system == 0 and m.command == 176]
    assert zero and all(not _after(px4, t, V, "COMMAND_ACK", 0.5) for t, _ in zero)


def test_px4_int32_parameters_travel_bytewise(px4) -> None:
    V, C = (1, 1), (1, 191)
    values = {m.param_id: m for _, m in px4.msgs if rec.src(m) == V and m.get_type() == "PARAM_VALUE"}
    assert ap.px4_param_value(values["MAV_SYS_ID"].param_value, values["MAV_SYS_ID"].param_type) == 1.0
    assert ap.px4_param_value(values["SDLOG_MODE"].param_value, 6) == -1.0   # a NaN on the wire
    stored = {}
    for t, m in px4.msgs:
        if rec.src(m) == C and m.get_type() == "PARAM_SET" and m.param_id == "COM_OBL_RC_ACT":
            after = [x for x in _after(px4, t, V, "PARAM_VALUE", 0.05) if x.param_id == "COM_OBL_RC_ACT"]
            stored[(m.param_type, struct.pack("<f", m.param_value))] = after[0] if after else None
    (ps,) = PX4_MULTICOPTER.params
    assert stored[(9, struct.pack("<f", 5.0))] is None                # REAL32: silently dropped
    cast = stored[(6, struct.pack("<f", 5.0))]
    assert ap.px4_param_value(cast.param_value, 6) == 1084227584       # a cast: garbage stored
    good = stored[(6, struct.pack("<f", ps.wire_value()))]             # the personality's encoding
    assert good is not None and ps.matches(good.param_value, good.param_type)
    assert ap.px4_param_value(good.param_value, 6) == 5.0


def test_px4_prearm_bit_and_armable_status_from_the_recording(px4) -> None:
    V = (1, 1)
    ss = [(t, m.onboard_control_sensors_health, m.onboard_control_sensors_present) for t, m in px4.msgs
          if rec.src(m) == V and m.get_type() == "SYS_STATUS"]
    hb = [(t, m.system_status, m.custom_mode) for t, m in px4.msgs if rec.src(m) == V and m.get_type() == "HEARTBEAT"]
    t_ready = next(t for t, h, _ in ss if h & be.MAV_SYS_STATUS_PREARM_CHECK)
    assert not any(p & be.MAV_SYS_STATUS_PREARM_CHECK for _, _, p in ss)   # in health only, never present
    first3 = next(t for t, st, _ in hb if st == 3)
    assert -0.2 <= first3 - t_ready <= 1.1   # system_status 3 comes with the bit (1 Hz heartbeat)
    assert t_ready == pytest.approx(3.7, abs=0.6)   # t 4.4-4.8 after the process start (tlog starts ~0.8 later)
    assert PX4_MULTICOPTER.arm_needs_prearm_bit and not ARDUROVER.arm_needs_prearm_bit


def test_px4_self_disarm_is_declared(px4) -> None:
    V, C = (1, 1), (1, 191)
    t_arm = next(t for t, m in px4.msgs if rec.src(m) == C and m.get_type() == "COMMAND_LONG" and m.command == 400
                 and 147.0 < t < 148.0)
    t_dis = next(t for t, m in px4.msgs if rec.src(m) == V and m.get_type() == "STATUSTEXT"
                 and m.text.startswith("Disarmed by auto preflight disarming"))
    assert t_dis - t_arm == pytest.approx(PX4_MULTICOPTER.self_disarm_s, abs=0.2)


def test_mavsdk_streams_offboard_setpoints_before_its_mode_command(px4_mavsdk) -> None:
    """MAVSDK's 2 setpoints 1 ms before DO_SET_MODE(129, 6, 0) were enough; the bridge waits 0.5 s."""
    G, V = (245, 190), (1, 1)
    t_mode = next(t for t, m in px4_mavsdk.msgs if rec.src(m) == G and m.get_type() == "COMMAND_LONG"
                  and m.command == 176 and m.param2 == 6)
    before = [t for t, m in px4_mavsdk.msgs if rec.src(m) == G and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
              and t < t_mode]
    assert len(before) == 2 and t_mode - before[0] < 0.01
    ack = _after(px4_mavsdk, t_mode, V, "COMMAND_ACK", 0.1)[0]
    assert ack.result == 0 and PX4_MULTICOPTER.setpoints_before_mode_s >= t_mode - before[0]
    hb = [m for _, m in px4_mavsdk.msgs if rec.src(m) == V and m.get_type() == "HEARTBEAT"]
    assert detect(hb[0].autopilot, hb[0].type) is PX4_MULTICOPTER


def test_two_px4_instances_are_systems_1_and_2(px4_two) -> None:
    vehicles = {rec.src(m) for _, m in px4_two.msgs if m.get_type() == "HEARTBEAT" and m.autopilot == 12}
    assert vehicles == {(ap.px4_sysid(0), 1), (ap.px4_sysid(1), 1)}
    companions = {(rec.src(m), m.type) for _, m in px4_two.msgs if m.get_type() == "HEARTBEAT" and m.autopilot == 8}
    assert ((1, 191), 18) in companions   # forwarded onto the GCS link: the node must filter by type


# --------------------------------------------------------------------------- on the wire
def test_new_actions_encode_as_the_recordings_show(px4) -> None:
    """The bytes the bridge sends to PX4: heartbeat type 6, PARAM_SET bytewise INT32, frame-5 setpoints."""
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    rx = mavlink.MAVLink(None)

    def wire(action):
        (m,) = rx.parse_buffer(mio.action_to_message(tx, action).pack(tx))
        return m

    hb = wire(be.SendHeartbeat(PX4_MULTICOPTER.heartbeat_type))
    rec_hb = next(m for _, m in px4.msgs if rec.src(m) == (1, 191) and m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (rec_hb.type, rec_hb.autopilot) == (6, 8)
    (ps,) = PX4_MULTICOPTER.params
    m = wire(be.SendParamSet(1, 1, ps.name, ps.wire_value(), ps.param_type))
    good = next(x for _, x in px4.msgs if rec.src(x) == (1, 191) and x.get_type() == "PARAM_SET"
                and x.param_id == "COM_OBL_RC_ACT" and x.param_type == 6 and x.param_value < 1e-30)
    assert (m.param_id, m.param_type) == (good.param_id, good.param_type)
    assert struct.pack("<f", m.param_value) == struct.pack("<f", good.param_value) == struct.pack("<i", 5)
    sp = wire(be.SendPositionTarget(1, 1, 350000000, -1200000000, 119.8, PX4_MULTICOPTER.target_type_mask,
                                    PX4_MULTICOPTER.target_frame))
    assert (sp.coordinate_frame, sp.type_mask, sp.target_system) == (5, 0x0DF8, 1)


# --------------------------------------------------------------------------- the look-ahead, by hand
def test_lookahead_distance_from_the_measured_rover() -> None:
    d = ARDUROVER.driving
    # 3^2 / (2 * 0.58) + 3 * 0.5 = 7.759 + 1.5
    assert la.lookahead_m(d.cruise_mps, d.brake_mps2, d.reaction_s) == pytest.approx(9.2586, abs=1e-4)
    assert la.lookahead_m(4.0, 0.58, 0.5) == pytest.approx(16.0 / 1.16 + 2.0)
    # slow (1.5 m/s): braking 1.94 m is inside WP_RADIUS 3 m, so the radius counts: 3 + 0.75
    assert la.lookahead_m(1.5, d.brake_mps2, d.reaction_s, d.reach_radius_m) == pytest.approx(3.75)
    cfg = bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=0.0, platform="ugv", drive_speed_mps=1.5)
    node = bn.BridgeNode(cfg, 0.0)
    node.ap = ARDUROVER
    assert node._lookahead() == pytest.approx(3.75)


def test_carrot_hand_worked_cases() -> None:
    L = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    # on the first leg, far from the corner: the full look-ahead straight ahead
    assert la.carrot(L, (1.0, 0.0), 0.0, 5.0, 1.0) == (6.0, (6.0, 0.0))
    # 1 m off the path: projected first (x = 2), then 5 m on
    s, p = la.carrot(L, (2.0, 1.0), 0.0, 5.0, 1.0)
    assert s == pytest.approx(7.0) and p == pytest.approx((7.0, 0.0))
    # at the corner with a wide corridor: round it (s = 10 + 4)
    s, p = la.carrot(L, (9.0, 0.0), 0.0, 5.0, 10.0)
    assert s == pytest.approx(14.0) and p == pytest.approx((10.0, 4.0))
    # 1 m before a right angle, corridor 0.5: chord (9, 0) -> (10, h) cuts the corner by h / sqrt(1 + h^2)
    s, p = la.carrot(L, (9.0, 0.0), 0.0, 5.0, 0.5)
    h = math.sqrt(0.25 / 0.75)   # h / sqrt(1 + h^2) = 0.5
    assert p == pytest.approx((10.0, h), abs=1e-6)
    # the end of the path is as far as it goes
    assert la.carrot(L, (10.0, 8.0), 0.0, 5.0, 1.0)[1] == pytest.approx((10.0, 10.0))
    # progress never goes back: a pose behind the progress projects onto it
    assert la.project(L, (0.0, 0.0), 12.0) == pytest.approx(12.0)


def test_carrot_chord_stays_in_the_corridor_on_a_staircase() -> None:
    """A* on a grid: a staircase of 45-degree steps; every carrot's chord stays within the corridor."""
    path = [(0.0, 0.0)]
    for k in range(8):
        x, y = path[-1]
        path.append((x + 5.0, y) if k % 2 == 0 else (x + 5.0, y + 5.0))
    cum = la.path_lengths(path)
    s_prog = 0.0
    pos = (0.0, 0.0)
    for _ in range(60):
        s_c, tgt = la.carrot(path, pos, s_prog, 9.26, 1.0, cum)
        s_p = la.project(path, pos, s_prog, cum)
        assert la.chord_deviation(path, pos, s_p, s_c, cum) <= 1.0 + 1e-9
        assert s_c >= s_p
        s_prog = s_p
        # move 1.5 m toward the carrot (a rover that follows its target)
        dx, dy = tgt[0] - pos[0], tgt[1] - pos[1]
        n = math.hypot(dx, dy)
        if n < 1e-9:
            break
        pos = (pos[0] + 1.5 * dx / n, pos[1] + 1.5 * dy / n) if n > 1.5 else tgt
    assert pos == pytest.approx(path[-1], abs=1e-6)


# --------------------------------------------------------------------------- the node per personality
class Harness:
    def __init__(self, cfg: bn.BridgeConfig) -> None:
        self.node = bn.BridgeNode(cfg, 0.0)
        self.t = 0.0
        self.out: list[tuple[float, object]] = [(0.0, a) for a in self.node.on_connected(0.0)]

    def feed(self, ev) -> list:
        acts = self.node.on_telemetry(ev, self.t)
        self.out += [(self.t, a) for a in acts]
        return acts

    def step(self, dt: float) -> list:
        self.t += dt
        acts = self.node.step(self.t)
        self.out += [(self.t, a) for a in acts]
        return acts

    def ack_pending(self, result: int = 0) -> None:
        p = self.node.pending
        assert p is not None
        self.feed(be.CommandAck(1, 1, p.action.command, result, 1, 191))


def _hb(autopilot: int, mav_type: int, custom_mode: int, armed: bool = False, status: int = 3) -> be.Heartbeat:
    return be.Heartbeat(1, 1, mav_type, autopilot, (128 if armed else 0) | 1, custom_mode, status)


def _gp(x: float, y: float, alt_amsl: float = 100.0, rel: float = 0.0) -> be.GlobalPosition:
    lat, lon = ORIGIN.aoi_to_latlon_e7(x, y)
    return be.GlobalPosition(1, 0, int(lat), int(lon), int(alt_amsl * 1000), int(rel * 1000), 0, 0, 0, 0)


def _ready(h: Harness, hb: be.Heartbeat, alt_amsl: float = 100.0) -> None:
    h.feed(hb)
    for _ in range(12):   # the stream requests, each ACKed
        if h.node.pending is not None and h.node.pending.purpose == "stream":
            h.ack_pending()
    h.feed(_gp(10.0, 10.0, alt_amsl))
    h.feed(be.HomePosition(1, *ORIGIN.aoi_to_latlon_e7(10.0, 10.0), int(alt_amsl * 1000)))


def test_mismatch_is_one_fatal_line() -> None:
    for platform, hb, want in (("ugv", _hb(12, 2, ap.PX4_HOLD), "PX4"),
                               ("ugv", _hb(3, 2, 0), "ArduCopter"),
                               ("uav", _hb(3, 10, 0), "ArduRover")):
        cfg = bn.BridgeConfig(sensor_id=3, frame=ORIGIN, altitude_m=0.0 if platform == "ugv" else 10.0,
                              platform=platform)
        h = Harness(cfg)
        acts = h.feed(hb)
        fatal = [a for a in acts if isinstance(a, be.Fatal)]
        assert len(fatal) == 1 and want in fatal[0].reason and "\n" not in fatal[0].reason
        st = [a.msg for a in acts if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)]
        assert st and st[-1].state == "down" and "failed" in st[-1].detail
        assert h.step(1.0) == []   # and then nothing: no heartbeat, no command
    # --autopilot px4 and an ArduCopter on the link
    h = Harness(bn.BridgeConfig(sensor_id=3, frame=ORIGIN, altitude_m=10.0, autopilot="px4"))
    assert isinstance(h.feed(_hb(3, 2, 0))[-1], be.Fatal)
    with pytest.raises(bn.BridgeConfigError, match="rover personality"):
        bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=0.0, platform="ugv", autopilot="px4")


def test_forced_px4_heartbeats_as_a_gcs_from_the_start() -> None:
    h = Harness(bn.BridgeConfig(sensor_id=3, frame=ORIGIN, altitude_m=10.0, autopilot="px4"))
    assert [a.mav_type for _, a in h.out if isinstance(a, be.SendHeartbeat)] == [6]
    h2 = Harness(bn.BridgeConfig(sensor_id=3, frame=ORIGIN, altitude_m=10.0))
    assert [a.mav_type for _, a in h2.out if isinstance(a, be.SendHeartbeat)] == [18]


def test_rover_speed_is_sent_again_after_every_guided_entry() -> None:
    cfg = bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=0.0, platform="ugv", drive_speed_mps=2.5)
    h = Harness(cfg)
    _ready(h, _hb(3, 10, ap.ROVER_MANUAL, status=4))
    assert h.node.pending.action.params[:2] == (1.0, 15.0)   # GUIDED 15
    h.ack_pending()
    h.feed(_hb(3, 10, ap.ROVER_GUIDED, status=4))
    assert h.node.pending.action.command == be.MAV_CMD_COMPONENT_ARM_DISARM
    h.ack_pending()
    speed = h.node.pending.action
    assert speed.command == be.MAV_CMD_DO_CHANGE_SPEED and speed.params[:3] == (1.0, 2.5, -1.0)
    h.ack_pending()
    h.feed(_hb(3, 10, ap.ROVER_GUIDED, armed=True, status=4))
    acts = h.node.on_plan(Plan(sensor_id=0, t_s=1.0, mode="detect", alt_m=0.0,
                               waypoints=((10.0, 40.0), (40.0, 40.0))), h.t)
    tg = [a for a in acts if isinstance(a, be.SendPositionTarget)]
    assert tg and tg[0].type_mask == 0x0DF8 and not any(
        isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_NAV_TAKEOFF for _, a in h.out)
    # GUIDED left and entered again (the rover then forgets its speed, measured)
    n_speed = h.node.counters.speed_commands
    h.feed(_hb(3, 10, ap.ROVER_HOLD, armed=False, status=3))     # disarmed by someone, in HOLD
    for _ in range(3):   # the node takes it back: GUIDED, arm, and DO_CHANGE_SPEED again
        p = h.node.pending
        if p is None or p.purpose == "speed":
            break
        h.ack_pending()
        if p.purpose == "mode":
            h.feed(_hb(3, 10, ap.ROVER_GUIDED, armed=False, status=4))
    assert h.node.pending is not None and h.node.pending.action.command == be.MAV_CMD_DO_CHANGE_SPEED
    assert h.node.counters.speed_commands == n_speed + 1


def test_px4_offboard_sequence_and_stream_cadence() -> None:
    h = Harness(bn.BridgeConfig(sensor_id=3, frame=ORIGIN, altitude_m=15.0))
    _ready(h, _hb(12, 2, ap.PX4_HOLD, status=3), alt_amsl=100.5)
    ps = [a for _, a in h.out if isinstance(a, be.SendParamSet)]
    assert len(ps) == 1 and ps[0].param_type == 6 and ps[0].value == ap.px4_param_int32(5)
    h.feed(be.ParamValue(1, "COM_OBL_RC_ACT", ap.px4_param_int32(5), 6))
    for _ in range(10):
        h.step(0.1)
    sp = [(t, a) for t, a in h.out if isinstance(a, be.SendPositionTarget)]
    modes = [(t, a) for t, a in h.out if isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_DO_SET_MODE]
    assert sp and modes and modes[0][0] - sp[0][0] >= 0.5 - 1e-9
    assert modes[0][1].params[:3] == (1.0, 6.0, 0.0)
    assert sp[0][1].alt_m == pytest.approx(115.5) and sp[0][1].frame == 5   # home AMSL + 15 m
    h.ack_pending()
    h.feed(_hb(12, 2, ap.PX4_OFFBOARD, status=0))   # OFFBOARD, not armable yet
    h.step(0.1)
    assert h.node.pending is None and h.node.phase == "waiting for the pre-arm checks"
    h.feed(be.SysStatus(1, be.MAV_SYS_STATUS_PREARM_CHECK))
    assert h.node.pending is not None and h.node.pending.purpose == "arm"
    # a command in flight does not pause the stream
    n0 = sum(isinstance(a, be.SendPositionTarget) for _, a in h.out)
    for _ in range(20):
        h.step(0.05)
    assert sum(isinstance(a, be.SendPositionTarget) for _, a in h.out) - n0 == 10   # 10 Hz over 1 s


@pytest.mark.slow
def test_bridge_exits_with_one_line_on_a_px4_for_a_ugv() -> None:
    """A real bridge process on UDP: a PX4 HEARTBEAT where the scenario says UGV -> one line, exit 2."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as zp:
        zp.bind(("127.0.0.1", 0))
        zport = zp.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "bridge", "--id", "0", "--scenario", str(PAPER),
                             "--master", f"udpin:127.0.0.1:{port}", "--mode", "peer",
                             "-l", f"tcp/127.0.0.1:{zport}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            hb = mav.heartbeat_encode(2, 12, 29, ap.PX4_HOLD, 3).pack(mav)
            deadline = time.monotonic() + 20.0
            while proc.poll() is None and time.monotonic() < deadline:
                s.sendto(hb, ("127.0.0.1", port))
                time.sleep(0.2)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "PX4" in lines[0] and "UGV" in lines[0] and "Traceback" not in err, err


def test_chunked_statustext_is_one_text() -> None:
    """ArduRover's "...set ACC_I" + "GNORE in mask" (id 1, chunks 0 and 1, measured) is one text."""
    h = Harness(bn.BridgeConfig(sensor_id=0, frame=ORIGIN, altitude_m=0.0, platform="ugv"))
    h.feed(_hb(3, 10, ap.ROVER_MANUAL, status=4))
    h.feed(be.StatusText(1, 6, "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_I", 1, 0))
    h.feed(be.StatusText(1, 6, "GNORE in mask", 1, 1))
    h.feed(be.StatusText(1, 2, "Arm: AHRS: not using configured AHRS type"))   # id 0: a text of its own
    assert [t for _, _, t in h.node.texts] == ["Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask",
                                              "Arm: AHRS: not using configured AHRS type"]
