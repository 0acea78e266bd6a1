"""The PX4 personality of the simulated autopilot against the measured PX4 SITL (SIH).

In process with real packed frames (tests/sim/autopilot/helpers.Gcs), and over real UDP on
127.0.0.1 through ``python -m sim.autopilot --personality px4`` for the addressing rules.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.autopilot.config import AutopilotConfig, BootTiming  # noqa: E402
from sim.autopilot.px4 import HOLD, LAND, MISSION, OFFBOARD, POSCTL, TAKEOFF, Px4Autopilot  # noqa: E402
from sim.copter import CopterLimits  # noqa: E402
from tests.sim.autopilot.helpers import FRAME, ROOT, Gcs, only  # noqa: E402

M = mavlink
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


def make(**kw) -> Px4Autopilot:
    base = dict(frame=FRAME, start_x_m=30.0, start_y_m=30.0, timing=BootTiming.px4(), fence=(0.0, 0.0, 60.0, 60.0),
                limits=CopterLimits(v_max_mps=5.0, climb_rate_mps=3.0, accel_max_mps2=3.0))
    base.update(kw)
    ap = Px4Autopilot(AutopilotConfig(**base))
    ap.add_link(0)
    return ap


class Px4Gcs(Gcs):
    """A GCS-type client (HEARTBEAT type 6 every second) so that PX4 sends it texts."""

    def run(self, seconds: float, dt: float = 0.05) -> list:
        got = []
        end = self.t + seconds
        while self.t < end - 1e-9:
            step = min(1.0, end - self.t)
            got += self.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            got += super().run(step, dt)
        return got


def setpoint(g: Gcs, x: float, y: float, height: float) -> list:
    lat, lon = FRAME.aoi_to_latlon_e7(x, y)
    return g.send(M.MAVLink_set_position_target_global_int_message(0, 1, 1, 5, 0x0DF8, lat, lon,
                                                                    FRAME.alt_m + height, 0, 0, 0, 0, 0, 0, 0, 0))


def stream(g: Gcs, seconds: float, x: float, y: float, height: float, hz: float = 10.0) -> None:
    for _ in range(int(seconds * hz)):
        setpoint(g, x, y, height)
        g.run(1.0 / hz)


def test_heartbeat_identity_modes_and_status() -> None:
    ap = make()
    g = Px4Gcs(ap)
    hb = only(g.run(1.0), "HEARTBEAT")[0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 12, HOLD) and hb.custom_mode == 0x03040000
    assert hb.system_status == 0                                   # not armable yet
    g.run(4.0)
    hb = only(g.run(1.0), "HEARTBEAT")[-1]
    assert (hb.base_mode, hb.system_status) == (29, 3)             # armable in Hold
    # ArduCopter's GUIDED numbering lands in AUTO.MISSION; no extra heartbeat on a change
    got = g.cmd(M.MAV_CMD_DO_SET_MODE, 1, 4)
    assert [m.result for m in only(got, "COMMAND_ACK")] == [0] and not only(got, "HEARTBEAT")
    assert ap.mode == MISSION == 0x04040000 and ap.system_status() == 0
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 4, 99) == 1 and "Unsupported auto mode\t" in g.texts()
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 99, 0) == 0 and ap.mode == MISSION   # accepted, nothing changes
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 4, 3) == 0 and ap.mode == HOLD
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == 0 and ap.mode == OFFBOARD == 0x00060000  # disarmed: accepted
    assert ap.base_mode() == 1 and ap.system_status() == 0        # ... but not armable without setpoints
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    # SET_MODE is acknowledged (176), even sent to system 0
    got = g.send(M.MAVLink_set_mode_message(0, 1, HOLD))
    assert [(a.command, a.result) for a in only(got, "COMMAND_ACK")] == [(176, 0)] and ap.mode == HOLD
    assert g.ack(M.MAV_CMD_DO_SEND_BANNER) == M.MAV_RESULT_UNSUPPORTED


def test_commands_to_system_zero_are_dropped_without_an_ack() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(5.0)
    got = g.send(M.MAVLink_command_long_message(0, 0, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))
    assert not only(got, "COMMAND_ACK") and ap.mode == HOLD
    got = g.send(M.MAVLink_command_long_message(2, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))
    assert not only(got, "COMMAND_ACK")                             # another system: ignored too
    got = g.send(M.MAVLink_command_long_message(0, 0, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0,
                                                0, 0))
    assert [a.result for a in only(got, "COMMAND_ACK")] == [0] and only(got, "AUTOPILOT_VERSION")
    assert only(got, "AUTOPILOT_VERSION")[0].flight_sw_version == 0xFF
    got = g.send(M.MAVLink_command_long_message(1, 0, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))
    assert [a.result for a in only(got, "COMMAND_ACK")] == [0]      # (sysid, 0) is fine


def test_statustext_only_toward_a_gcs_type_link_and_late_delivery() -> None:
    ap = make()
    ap.add_link(1)
    comp = Gcs(ap, link=0)        # a companion heartbeating as type 18
    gcs = Gcs(ap, sysid=255, compid=190, link=1)
    comp.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    assert comp.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 1       # before armable: refused ...
    assert not comp.texts()                                       # ... with no text on a type-18 link
    got = gcs._recv(ap.handle(1, _frame(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), gcs), 0.5))
    texts = [m.text for m in only(got, "STATUSTEXT")]
    assert texts == ["Arming denied: Resolve system health failures firs", "t\t"]   # delivered late, 2 chunks
    assert len({m.id for m in only(got, "STATUSTEXT")}) == 1


def _frame(msg, g: Gcs):
    (m,) = M.MAVLink(None).parse_buffer(msg.pack(g.tx))
    return m


def test_unasked_flood_and_set_message_interval() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(6.0, dt=0.01)
    n = Counter(m.get_type() for t, m in g.log if 5.0 <= t < 6.0)
    assert 380 <= sum(n.values()) <= 430                                   # measured ~405 msg/s
    assert n["ATTITUDE"] >= 95 and n["GLOBAL_POSITION_INT"] >= 45
    assert g.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert g.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000) == 0
    g.run(1.0, dt=0.01)
    n = Counter(m.get_type() for t, m in g.log if 6.05 <= t < 7.0)
    assert n["ATTITUDE"] == 0 and 9 <= n["GLOBAL_POSITION_INT"] <= 11
    got = g.send(M.MAVLink_request_data_stream_message(1, 1, 0, 2, 1))  # ignored
    assert not only(got, "COMMAND_ACK")


def test_global_position_not_sent_before_it_is_valid() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(0.4, dt=0.01)
    assert "GLOBAL_POSITION_INT" not in g.types() and "ATTITUDE" in g.types()
    g.run(0.3, dt=0.01)
    assert all(m.lat != 0 for t, m in g.log if m.get_type() == "GLOBAL_POSITION_INT")


def test_int32_params_bytewise_and_type_must_match() -> None:
    ap = make()
    g = Px4Gcs(ap)
    (pv,) = only(g.send(M.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1)), "PARAM_VALUE")
    assert pv.param_type == 6 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1
    assert pv.param_index != 65535 and pv.param_count == len(ap.params)
    # REAL32 for an INT32 parameter: silently dropped
    assert not g.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 5.0, 9))
    assert ap.param("COM_OBL_RC_ACT") == 0
    # INT32 with the value cast (ArduPilot style): stored as the float's bits
    g.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 5.0, 6))
    assert ap.param("COM_OBL_RC_ACT") == 1084227584
    # bytewise: 5
    bw = struct.unpack("<f", struct.pack("<i", 5))[0]
    (pv,) = only(g.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", bw, 6)), "PARAM_VALUE")
    assert ap.param("COM_OBL_RC_ACT") == 5
    # a float parameter with type 6: dropped
    assert not g.send(M.MAVLink_param_set_message(1, 1, b"COM_DISARM_PRFLT", 5.0, 6))


def test_offboard_takeoff_loss_failover_and_return() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(5.0)
    stream(g, 0.5, 30.0, 30.0, 20.0)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == 0 and ap.mode == OFFBOARD
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0 and "Armed by external command\t" in g.texts()
    stream(g, 15.0, 30.0, 30.0, 20.0)
    assert ap.pos[2] == pytest.approx(20.0, abs=0.5) and "Takeoff detected\t" in g.texts()
    t_last = g.t - 0.1   # the last setpoint went out before the last tenth of a second
    g.run(3.0, dt=0.01)
    (t_fail,) = [t for t, m in g.log if m.get_type() == "STATUSTEXT" and m.text == "Failsafe activated\t"]
    assert t_fail - t_last == pytest.approx(1.02, abs=0.06)                 # measured 1.02 s
    assert ap.mode == POSCTL and ap.system_status() == 5 and ap.base_mode() == 209
    assert ap.pos[2] < 20.0 - 0.5                                          # it sinks without sticks
    setpoint(g, 30.0, 30.0, 20.0)
    g.run(0.2)
    assert ap.mode == OFFBOARD and ap.system_status() == 4                 # back by itself
    # armed, OFFBOARD is refused without fresh setpoints (no text)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 4, 3) == 0
    g.run(1.5)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == 1 and ap.mode == HOLD


def test_takeoff_altitude_is_amsl() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(5.0)
    assert g.ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0 and ap.mode == TAKEOFF   # relative 10 m
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert "Already higher than takeoff altitude\t" in g.texts()
    g.run(6.0)
    assert ap.armed and ap.pos[2] == 0.0                                   # armed, on the ground
    assert g.ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, FRAME.alt_m + 10.0) == 0
    g.run(12.0)
    assert ap.pos[2] == pytest.approx(10.0, abs=0.3) and ap.mode == HOLD   # then Hold (COM_TAKEOFF_ACT 0)
    assert g.ack(M.MAV_CMD_NAV_LAND) == 0 and ap.mode == LAND
    g.run(20.0)
    texts = g.texts()
    assert "Landing detected\t" in texts and "Disarmed by landing\t" in texts
    assert not ap.armed and ap.mode == HOLD                                # the mode before LAND comes back


def test_armed_on_the_ground_disarms_after_about_11_s() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(5.0)
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    t_arm = g.t
    g.run(13.0, dt=0.05)
    (t,) = [t for t, m in g.log if m.get_type() == "STATUSTEXT" and "auto preflight disarming" in m.text]
    assert t - t_arm == pytest.approx(11.1, abs=0.15) and not ap.armed


def test_sys_status_prearm_bit_in_health_only() -> None:
    ap = make()
    g = Px4Gcs(ap)
    g.run(5.0, dt=0.05)
    s = [m for t, m in g.log if m.get_type() == "SYS_STATUS"]
    bit = M.MAV_SYS_STATUS_PREARM_CHECK
    assert not s[0].onboard_control_sensors_health & bit
    assert s[-1].onboard_control_sensors_health & bit
    assert not (s[-1].onboard_control_sensors_present | s[-1].onboard_control_sensors_enabled) & bit


# --------------------------------------------------------------------------- over real UDP
def test_udp_instance_sends_first_and_answers_only_the_first_peer() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        remote_base = probe.getsockname()[1]
    if remote_base + 41 > 65535:
        pytest.skip("no room for the PX4 port layout above the free port")
    first = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    first.bind(("127.0.0.1", remote_base + 1))                 # where instance 1 sends: 14540 + i
    first.settimeout(0.2)
    second = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    second.bind(("127.0.0.1", 0))
    second.settimeout(0.2)
    ap = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "2", "--scenario", str(SMALL),
                           "--personality", "px4", "--instance", "1", "--sysid", "2",
                           "--udp-remote-base", str(remote_base)], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    try:
        rx = M.MAVLink(None)
        rx.robust_parsing = True
        src = None
        deadline = time.monotonic() + 20
        while src is None and time.monotonic() < deadline:     # PX4 starts the conversation
            try:
                data, src = first.recvfrom(65536)
            except TimeoutError:
                continue
        assert src == ("127.0.0.1", remote_base + 40 + 1), src  # from 14580 + i
        tx1 = M.MAVLink(None, 2, 191)
        tx2 = M.MAVLink(None, 2, 192)
        first.sendto(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx1), src)
        # the second client's command is executed, but its ACK goes to the first peer
        second.sendto(M.MAVLink_command_long_message(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(tx2),
                      src)
        acks, got_second = [], 0
        end = time.monotonic() + 3.0
        while time.monotonic() < end and not acks:
            try:
                data, _ = first.recvfrom(65536)
                acks += [m for m in rx.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
            except TimeoutError:
                pass
        try:
            while True:
                second.recvfrom(65536)
                got_second += 1
        except TimeoutError:
            pass
        assert [(a.target_system, a.target_component, a.result) for a in acks] == [(2, 192, 0)]
        assert got_second == 0
    finally:
        ap.terminate()
        out = ap.communicate(timeout=10)[0]
        first.close()
        second.close()
    assert "PX4 sysid 2 listening on udp:127.0.0.1:" in out, out


def test_bad_personality_and_platform_mismatch_are_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "sim.autopilot", "--id", "2", "--personality", "inav"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--personality" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "sim.autopilot", "--id", "2", "--scenario", str(SMALL),
                        "--personality", "ardurover"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "is a UAV" in r.stderr, r.stderr
