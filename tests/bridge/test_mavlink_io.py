"""bridge.mavlink_io: connection strings, keys, frames, signing, the Link; node <-> vehicle over bytes."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from bridge import events as be
from bridge import mavlink_io as mio
from bridge import node as bn
from protocol.errors import MttError
from protocol.frames import GeoFrame
from protocol.messages import LinkStatus, Plan, Pose
from sim.autopilot import AutopilotConfig, BootTiming, SimAutopilot
from sim.copter import CopterLimits

mavlink = mio.mavlink
FRAME = GeoFrame(-35.363261, 149.165230, 584.0)


# --------------------------------------------------------------------------- connection strings
@pytest.mark.parametrize("text, kind, host, port", [
    ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760),
    ("tcp:localhost:5770", "tcp", "localhost", 5770),
    ("tcpin:0.0.0.0:5760", "tcpin", "0.0.0.0", 5760),
    ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550),      # pymavlink's legacy "udp:" listens
    ("127.0.0.1:14551", "udpin", "127.0.0.1", 14551),          # pymavlink: bare HOST:PORT is udp input
    ("udpout:10.0.0.2:14550", "udpout", "10.0.0.2", 14550),
    ("UDPOUT:host-1.local:14550", "udpout", "host-1.local", 14550),
])
def test_network_connection_strings(text: str, kind: str, host: str, port: int) -> None:
    spec = mio.parse_master(text)
    assert (spec.kind, spec.host, spec.port) == (kind, host, port)
    assert spec.url() == f"{kind}:{host}:{port}"


@pytest.mark.parametrize("text, device, baud", [
    ("/dev/ttyUSB0", "/dev/ttyUSB0", 115200),
    ("/dev/ttyACM0,57600", "/dev/ttyACM0", 57600),     # MAVProxy --master DEVICE,BAUD
    ("/dev/serial/by-id/usb-ArduPilot_fmuv3-if00:921600", "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00", 921600),
    ("COM3", "COM3", 115200),
])
def test_serial_connection_strings(text: str, device: str, baud: int) -> None:
    spec = mio.parse_master(text)
    assert (spec.kind, spec.device, spec.baud) == ("serial", device, baud)


@pytest.mark.parametrize("text, needle", [
    ("", "empty"),
    ("tcp:127.0.0.1", "HOST:PORT"),
    ("tcp:127.0.0.1:0", "outside 1-65535"),
    ("tcp:127.0.0.1:70000", "outside 1-65535"),
    ("udpout::14550", "HOST:PORT"),
    ("mcast:", "not supported"),
    ("foo", "expected tcp:HOST:PORT"),
    ("/dev/ttyUSB0,0", "not a serial speed"),
])
def test_bad_connection_strings_give_one_clear_line(text: str, needle: str) -> None:
    with pytest.raises(mio.ConnectionStringError) as exc:
        mio.parse_master(text)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and msg.startswith("--master")
    assert isinstance(exc.value, MttError) and exc.value.connection == text.strip() and exc.value.reason in msg


# --------------------------------------------------------------------------- keys
def test_signing_keys(tmp_path: Path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    (tmp_path / "short.key").write_bytes(raw[:31])
    assert mio.load_signing_key(tmp_path / "raw.key") == raw
    assert mio.load_signing_key(tmp_path / "hex.key") == raw
    with pytest.raises(mio.SigningKeyError, match="32-byte key.*got 31 bytes"):
        mio.load_signing_key(tmp_path / "short.key")
    with pytest.raises(mio.SigningKeyError, match="no such file"):
        mio.load_signing_key(tmp_path / "missing.key")


def test_signing_timestamp_epoch() -> None:
    assert mio.signing_timestamp(1420070400 + 1.5) == 150_000  # 10 us units since 2015-01-01


# --------------------------------------------------------------------------- numbers and frames
def test_node_numbers_are_pymavlinks() -> None:
    m = mavlink
    assert (be.MAV_CMD_NAV_TAKEOFF, be.MAV_CMD_NAV_LAND, be.MAV_CMD_DO_SET_MODE, be.MAV_CMD_COMPONENT_ARM_DISARM,
            be.MAV_CMD_SET_MESSAGE_INTERVAL, be.MAV_CMD_REQUEST_MESSAGE, be.MAV_CMD_GET_HOME_POSITION) == (
        m.MAV_CMD_NAV_TAKEOFF, m.MAV_CMD_NAV_LAND, m.MAV_CMD_DO_SET_MODE, m.MAV_CMD_COMPONENT_ARM_DISARM,
        m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE, m.MAV_CMD_GET_HOME_POSITION)
    assert (be.MSG_GLOBAL_POSITION_INT, be.MSG_HOME_POSITION, be.MSG_ATTITUDE, be.MSG_SYS_STATUS,
            be.MSG_EXTENDED_SYS_STATE, be.MSG_GPS_RAW_INT) == (
        m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_HOME_POSITION, m.MAVLINK_MSG_ID_ATTITUDE,
        m.MAVLINK_MSG_ID_SYS_STATUS, m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, m.MAVLINK_MSG_ID_GPS_RAW_INT)
    assert be.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    pos_only = (m.POSITION_TARGET_TYPEMASK_VX_IGNORE | m.POSITION_TARGET_TYPEMASK_VY_IGNORE
                | m.POSITION_TARGET_TYPEMASK_VZ_IGNORE | m.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | m.POSITION_TARGET_TYPEMASK_AY_IGNORE | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | m.POSITION_TARGET_TYPEMASK_YAW_IGNORE | m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert be.TYPE_MASK_POSITION_ONLY == pos_only == 3576
    assert (be.MAV_DATA_STREAM_POSITION, be.MAV_DATA_STREAM_EXTRA1, be.MAV_DATA_STREAM_EXTENDED_STATUS) == (
        m.MAV_DATA_STREAM_POSITION, m.MAV_DATA_STREAM_EXTRA1, m.MAV_DATA_STREAM_EXTENDED_STATUS)


def _wire(msg, tx, rx):
    """Pack with one endpoint, parse with another (real bytes)."""
    buf = msg.pack(tx)
    tx.seq = (tx.seq + 1) % 256
    out = rx.parse_buffer(buf) or []
    return [m for m in out if m.get_type() != "BAD_DATA"]


def test_actions_encode_to_the_expected_frames() -> None:
    tx = mavlink.MAVLink(None, 1, 191)
    rx = mavlink.MAVLink(None, 1, 1)
    (m,) = _wire(mio.action_to_message(tx, be.SendHeartbeat()), tx, rx)
    assert (m.type, m.autopilot, m.get_srcComponent()) == (18, 8, 191)  # ONBOARD_CONTROLLER, INVALID
    (m,) = _wire(mio.action_to_message(tx, be.SendPositionTarget(1, 1, -353632610, 1491652300, 20.0)), tx, rx)
    assert m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
    assert (m.coordinate_frame, m.type_mask, m.lat_int, m.lon_int, m.alt) == (6, 3576, -353632610, 1491652300, 20.0)
    (m,) = _wire(mio.action_to_message(tx, be.SendCommand(1, 1, 400, (1, 0, 0, 0, 0, 0, 0), 2)), tx, rx)
    assert (m.command, m.confirmation, m.param1) == (400, 2, 1.0)
    (m,) = _wire(mio.action_to_message(tx, be.SendSetMode(1, 4)), tx, rx)
    assert (m.get_type(), m.base_mode, m.custom_mode) == ("SET_MODE", 1, 4)
    (m,) = _wire(mio.action_to_message(tx, be.SendRequestDataStream(1, 1, 6, 10)), tx, rx)
    assert (m.req_stream_id, m.req_message_rate, m.start_stop) == (6, 10, 1)
    with pytest.raises(TypeError):
        mio.action_to_message(tx, be.Reconnect())  # type: ignore[arg-type]


def test_telemetry_decodes_to_events() -> None:
    tx = mavlink.MAVLink(None, 1, 1)
    rx = mavlink.MAVLink(None, 1, 191)
    msgs = [
        mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3),
        mavlink.MAVLink_global_position_int_message(1000, -353632610, 1491652300, 604000, 20000, 100, -200, 5, 9000),
        mavlink.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0),
        mavlink.MAVLink_home_position_message(-353632610, 1491652300, 584000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0),
        mavlink.MAVLink_command_ack_message(400, 4, 0, 0, 1, 191),
        mavlink.MAVLink_statustext_message(2, b"Arm: Need Position Estimate", 0, 0),
        mavlink.MAVLink_extended_sys_state_message(0, 2),
        mavlink.MAVLink_gps_raw_int_message(0, 3, 0, 0, 0, 0, 0, 0, 0, 10),
    ]
    evs = [mio.to_event(m) for msg in msgs for m in _wire(msg, tx, rx)]
    assert evs[0] == be.Heartbeat(1, 1, 2, 3, 217, 4, 4) and evs[0].armed
    assert evs[1] == be.GlobalPosition(1, 1000, -353632610, 1491652300, 604000, 20000, 100, -200, 5, 9000)
    assert evs[2].yaw_rad == pytest.approx(0.3)
    assert evs[3] == be.HomePosition(1, -353632610, 1491652300, 584000)
    assert evs[4] == be.CommandAck(1, 1, 400, 4, 1, 191)
    assert evs[5] == be.StatusText(1, 2, "Arm: Need Position Estimate")
    assert evs[6] == be.ExtendedSysState(1, 2) and evs[7] == be.GpsRaw(1, 3, 10)
    assert mio.to_event(mavlink.MAVLink_vfr_hud_message(0, 0, 0, 0, 0, 0)) is None


# --------------------------------------------------------------------------- signing
def _keyed(mav, key: bytes | None, link_id: int = 0):
    mav.robust_parsing = True  # a bad frame becomes BAD_DATA, as on a Link
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = mio.signing_timestamp()
        mav.signing.allow_unsigned_callback = lambda _m, _i: False
    return mav


def test_signed_frames_accepted_unsigned_and_wrong_key_rejected() -> None:
    key = bytes(range(32))
    rx = _keyed(mavlink.MAVLink(None, 1, 191), key)
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3)
    good = _keyed(mavlink.MAVLink(None, 1, 1), key, link_id=3)
    assert len(_wire(hb, good, rx)) == 1 and rx.signing.goodsig_count == 1
    plain = _keyed(mavlink.MAVLink(None, 1, 1), None)
    assert _wire(hb, plain, rx) == [] and rx.signing.reject_count == 1
    other = _keyed(mavlink.MAVLink(None, 1, 1), bytes(32), link_id=4)
    assert _wire(hb, other, rx) == [] and rx.signing.reject_count == 2
    # and the signed frame really is signed (13-byte signature block)
    buf = hb.pack(_keyed(mavlink.MAVLink(None, 1, 1), key))
    assert buf[2] & mavlink.MAVLINK_IFLAG_SIGNED


# --------------------------------------------------------------------------- the Link on real sockets
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_link_refused_is_one_line_and_quiet(capsys) -> None:
    link = mio.Link(mio.parse_master(f"tcp:127.0.0.1:{_free_port()}"))
    t0 = time.monotonic()
    with pytest.raises(mio.LinkError) as exc:
        link.open()
    assert time.monotonic() - t0 < 1.0
    assert "refused" in str(exc.value).lower() and "\n" not in str(exc.value)
    assert capsys.readouterr().out == ""  # pymavlink's "sleeping" retries are swallowed


def test_link_tcp_signed_send_receive_and_eof() -> None:
    key = bytes(range(1, 33))
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    link = mio.Link(mio.parse_master(f"tcp:127.0.0.1:{port}"), signing_key=key)
    link.open()
    peer, _ = srv.accept()
    peer.settimeout(2.0)
    try:
        link.send(be.SendHeartbeat())
        vehicle = _keyed(mavlink.MAVLink(None, 1, 1), key, link_id=9)
        data = peer.recv(4096)
        (m,) = [x for x in (vehicle.parse_buffer(data) or []) if x.get_type() != "BAD_DATA"]
        assert m.get_type() == "HEARTBEAT" and m.get_signed() and vehicle.signing.goodsig_count == 1
        # signed from the vehicle: accepted; unsigned: rejected and counted
        peer.sendall(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3).pack(vehicle))
        peer.sendall(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3).pack(mavlink.MAVLink(None, 1, 1)))
        got: list = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and (len(got) < 1 or link.rejected < 1):
            got += link.recv_messages()
            time.sleep(0.01)
        assert [g.get_type() for g in got] == ["HEARTBEAT"] and link.rejected == 1
        peer.close()
        with pytest.raises(mio.LinkError, match="closed"):
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                link.recv_messages()
                time.sleep(0.01)
    finally:
        link.close()
        srv.close()


def test_link_udp_out_and_in() -> None:
    rx_port = _free_port()
    listener = mio.Link(mio.parse_master(f"udpin:127.0.0.1:{rx_port}"), source_system=1, source_component=1)
    listener.open()
    sender = mio.Link(mio.parse_master(f"udpout:127.0.0.1:{rx_port}"))
    sender.open()
    try:
        sender.send(be.SendHeartbeat())
        got: list = []
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = listener.recv_messages()
            time.sleep(0.01)
        assert got and got[0].get_type() == "HEARTBEAT" and got[0].get_srcComponent() == 191
        listener.send(be.SendHeartbeat())  # udpin replies to the last sender
        back: list = []
        deadline = time.monotonic() + 2.0
        while not back and time.monotonic() < deadline:
            back = sender.recv_messages()
            time.sleep(0.01)
        assert back and back[0].get_type() == "HEARTBEAT"
    finally:
        listener.close()
        sender.close()


# --------------------------------------------------------------------------- node <-> vehicle over bytes
class Wire:
    """A BridgeNode and a SimAutopilot joined by packed MAVLink frames, on one clock."""

    def __init__(self, ap_cfg: AutopilotConfig, br_cfg: bn.BridgeConfig, ap_key: bytes | None = None,
                 br_key: bytes | None = None) -> None:
        self.ap = SimAutopilot(ap_cfg)
        self.ap.add_link(0)
        self.ap_mav = _keyed(mavlink.MAVLink(None, 1, 1), ap_key, 1)
        self.br_mav = _keyed(mavlink.MAVLink(None, 1, 191), br_key, 2)
        self.t = 0.0
        self.node = bn.BridgeNode(br_cfg, 0.0)
        self.published: list = []
        self.to_ap: list = []
        self.ack_count: dict[int, int] = {}
        self.cmd_count: dict[int, int] = {}
        self._do(self.node.on_connected(0.0))

    def _deliver_to_node(self, outs: list) -> None:
        for _link, msg in outs:
            for m in _wire(msg, self.ap_mav, self.br_mav):
                if m.get_type() == "COMMAND_ACK":
                    self.ack_count[m.command] = self.ack_count.get(m.command, 0) + 1
                ev = mio.to_event(m)
                if ev is not None:
                    self._do(self.node.on_telemetry(ev, self.t))

    def _do(self, actions: list) -> None:
        for a in actions:
            if isinstance(a, be.Publish):
                self.published.append(a.msg)
            elif isinstance(a, be.Reconnect):
                self._do(self.node.on_connected(self.t))
            else:
                for m in _wire(mio.action_to_message(self.br_mav, a), self.br_mav, self.ap_mav):
                    if m.get_type() == "COMMAND_LONG":
                        self.cmd_count[m.command] = self.cmd_count.get(m.command, 0) + 1
                    self.to_ap.append(m)

    def run(self, seconds: float, dt: float = 0.02) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t += dt
            self._deliver_to_node(self.ap.advance(self.t))
            self._do(self.node.step(self.t))
            while self.to_ap:
                m = self.to_ap.pop(0)
                self._deliver_to_node(self.ap.handle(0, m, self.t))

    def poses(self) -> list[Pose]:
        return [m for m in self.published if isinstance(m, Pose)]

    def statuses(self) -> list[LinkStatus]:
        return [m for m in self.published if isinstance(m, LinkStatus)]


def _cfgs(**ap_kw):
    ap = AutopilotConfig(frame=FRAME, start_x_m=30.0, start_y_m=50.0,
                         limits=CopterLimits(v_max_mps=4.0, climb_rate_mps=2.5, accel_max_mps2=2.5),
                         fence=(0.0, 0.0, 100.0, 100.0), timing=BootTiming.scaled(2.0, 1.0), **ap_kw)
    br = bn.BridgeConfig(sensor_id=6, frame=FRAME, altitude_m=20.0)
    return ap, br


def test_bridge_flies_the_simulated_autopilot_over_mavlink_frames() -> None:
    ap_cfg, br_cfg = _cfgs()
    w = Wire(ap_cfg, br_cfg)
    w.run(1.0)
    plan = Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((40.0, 50.0), (40.0, 60.0), (30.0, 60.0)))
    w._do(w.node.on_plan(plan, w.t))
    w.run(30.0)
    p = w.poses()[-1]
    assert (p.x_m, p.y_m, p.alt_m) == pytest.approx((30.0, 60.0, 20.0), abs=0.3)
    assert w.node.counters.waypoints_reached == 2
    # the vehicle passed near every waypoint
    for wx, wy in plan.waypoints:
        assert min(abs(q.x_m - wx) + abs(q.y_m - wy) for q in w.poses()) < 2.0
    # each COMMAND_LONG got exactly one ACK, and none was re-sent
    assert w.ack_count == w.cmd_count and w.node.counters.retransmits == 0
    assert w.node.counters.unmatched_acks == 0
    # arming was refused until the EKF had a position (boot 2 s), then flew
    assert w.ap.armed and w.ap.mode == 4
    states = [s.state for s in w.statuses()]
    assert states[0] == "down" and "up" in states and set(states[states.index("up"):]) == {"up"}
    # ~10 Hz of poses
    times = [q.t_s for q in w.poses()]
    assert len(times) / (times[-1] - times[0]) == pytest.approx(10.0, rel=0.05)


def test_legacy_autopilot_without_set_message_interval() -> None:
    ap_cfg, br_cfg = _cfgs(message_interval=False)
    w = Wire(ap_cfg, br_cfg)
    w.run(14.0)
    assert w.cmd_count[be.MAV_CMD_SET_MESSAGE_INTERVAL] == 1  # UNSUPPORTED once: straight to the fallback
    assert w.node.streams_state == "legacy" and w.poses() and w.node.airborne


def test_signed_both_ways_flies_unsigned_vehicle_is_rejected() -> None:
    key = bytes(range(7, 39))
    ap_cfg, br_cfg = _cfgs()
    w = Wire(ap_cfg, br_cfg, ap_key=key, br_key=key)
    w.run(14.0)
    assert w.node.airborne and w.br_mav.signing.goodsig_count > 0 and w.ap_mav.signing.goodsig_count > 0
    w2 = Wire(ap_cfg, br_cfg, ap_key=None, br_key=key)
    w2.run(3.0)
    assert not w2.node.link_up and w2.br_mav.signing.reject_count > 0 and w2.poses() == []
