"""The simulated ArduCopter (sim.autopilot): the vehicle, the server, the shell, real clients."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.errors import MttError  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from sim.autopilot import (  # noqa: E402
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
    AutopilotConfig,
    AutopilotError,
    AutopilotServer,
    BootTiming,
    SimAutopilot,
)
from sim.copter import CopterLimits  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"
FRAME = GeoFrame(-35.363261, 149.165230, 584.0)
LIMITS = CopterLimits(v_max_mps=4.0, climb_rate_mps=2.5, accel_max_mps2=2.5)
FAST = BootTiming.scaled(2.0, 1.0)


def make(**kw) -> SimAutopilot:
    base = dict(frame=FRAME, start_x_m=30.0, start_y_m=50.0, limits=LIMITS, timing=FAST)
    base.update(kw)
    ap = SimAutopilot(AutopilotConfig(**base))
    ap.add_link(0)
    return ap


class Gcs:
    """A client on link 0 of an in-process SimAutopilot: real packed frames both ways."""

    def __init__(self, ap: SimAutopilot, sysid: int = 1, compid: int = 191, link: int = 0) -> None:
        self.ap = ap
        self.link = link
        self.tx = mavlink.MAVLink(None, sysid, compid)
        self.rx = mavlink.MAVLink(None, 255, 0)
        self.rx.robust_parsing = True
        self.t = 0.0
        self.log: list[tuple[float, object]] = []  # what this link received

    def _recv(self, outs) -> list:
        got = []
        for link, msg in outs:
            if link is None or link == self.link:
                for m in self.rx.parse_buffer(msg.pack(self.ap_mav())) or []:
                    got.append(m)
                    self.log.append((self.t, m))
        return got

    def ap_mav(self):
        if not hasattr(self, "_apm"):
            self._apm = mavlink.MAVLink(None, 1, 1)
        return self._apm

    def send(self, msg, dt: float = 0.0) -> list:
        self.t += dt
        (m,) = mavlink.MAVLink(None).parse_buffer(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) % 256
        return self._recv(self.ap.handle(self.link, m, self.t))

    def cmd(self, command: int, *params: float, dt: float = 0.0) -> list:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p), dt)

    def ack(self, command: int, *params: float) -> int:
        acks = [m for m in self.cmd(command, *params) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1
        return acks[0].result

    def run(self, seconds: float, dt: float = 0.05) -> list:
        got = []
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = min(end, self.t + dt)
            got += self._recv(self.ap.advance(self.t))
        return got

    def types(self, t0: float = -1.0, t1: float = 1e9) -> set[str]:
        return {m.get_type() for t, m in self.log if t0 <= t < t1}

    def texts(self, t0: float = -1.0) -> list[str]:
        return [m.text for t, m in self.log if t >= t0 and m.get_type() == "STATUSTEXT"]


def only(got: list, mtype: str) -> list:
    return [m for m in got if m.get_type() == mtype]


def fly_ready(ap: SimAutopilot, alt: float = 20.0) -> Gcs:
    g = Gcs(ap)
    g.run(2.1)
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
    assert g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == 0
    g.run(alt / 2.5 + 3.0)
    assert ap.pos[2] == pytest.approx(alt, abs=0.2)
    return g


def target_global(g: Gcs, x: float, y: float, alt: float, frame: int = 6, mask: int = 3576) -> list:
    lat, lon = FRAME.aoi_to_latlon_e7(x, y)
    return g.send(mavlink.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, mask, lat, lon, alt,
                                                                          0, 0, 0, 0, 0, 0, 0, 0))


# --------------------------------------------------------------------------- boot and streams
def test_nothing_streams_until_requested() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(35.0)
    assert g.types() <= {"HEARTBEAT", "STATUSTEXT", "PARAM_VALUE", "TIMESYNC", "GPS_GLOBAL_ORIGIN"}
    hbs = [t for t, m in g.log if m.get_type() == "HEARTBEAT"]
    assert len(hbs) == 36 and np.allclose(np.diff(hbs), 1.0, atol=0.06)
    assert len([1 for _, m in g.log if m.get_type() == "TIMESYNC"]) == 3  # every 10 s, tc1 0
    (pv,) = [m for _, m in g.log if m.get_type() == "PARAM_VALUE"]
    assert pv.param_id == "STAT_RUNTIME" and pv.param_index == 65535


def test_boot_timeline_sitl_profile() -> None:
    ap = make(timing=BootTiming.sitl())
    g = Gcs(ap)
    for mid in (33, 242, 32):
        assert g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 200_000) == 0
    assert [m.get_type() for m in g.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 242)] == ["COMMAND_ACK"]  # nothing yet
    g.run(45.0)
    gpi = [(t, m) for t, m in g.log if m.get_type() == "GLOBAL_POSITION_INT"]
    assert all(m.lat == 0 and m.lon == 0 for t, m in gpi if t < 9.95)
    assert all(m.lat != 0 for t, m in gpi if t > 10.05)
    assert min(t for t, m in g.log if m.get_type() == "HOME_POSITION") == pytest.approx(20.0, abs=0.06)
    assert min(t for t, m in g.log if m.get_type() == "LOCAL_POSITION_NED") == pytest.approx(41.8, abs=0.06)
    n = len([1 for t, m in gpi if 30 <= t < 40])
    assert n == pytest.approx(50, abs=1)  # 5 Hz


def _arm_texts(g: Gcs) -> tuple[int, list[str]]:
    got = g.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    (ack,) = only(got, "COMMAND_ACK")
    return ack.result, [m.text for m in only(got, "STATUSTEXT") if m.severity == 2]


def test_arming_rules_depend_on_the_mode() -> None:
    """Both recordings: sensor checks everywhere, home and position only where the mode needs them."""
    ap = make()  # the SITL profile scaled to EKF-ready at 2 s: accels 0.62, gyros 1.11, home 0.96 s
    g = Gcs(ap)
    g.run(0.1)
    assert _arm_texts(g) == (4, ["Arm: Accels inconsistent", "Arm: EKF attitude is bad",
                                 "Arm: AHRS: not using configured AHRS type"])  # first attempt, STABILIZE
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0 and ap.mode == GUIDED  # disarmed: any mode
    g.run(0.6)
    assert _arm_texts(g) == (4, ["Arm: Gyros inconsistent", "Arm: AHRS: waiting for home"])
    g.run(0.5)
    assert _arm_texts(g) == (4, ["Arm: Need Position Estimate"])
    assert g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 4  # disarmed: FAILED
    g.send(mavlink.MAVLink_set_mode_message(1, 1, STABILIZE))
    assert _arm_texts(g) == (0, []) and ap.armed  # STABILIZE arms before the EKF uses GPS
    g.run(0.1)
    assert ap.heartbeat().base_mode == 209  # measured: armed, no 0x08 in STABILIZE
    # armed without a position: the modes that need one are refused, the others are not
    got = g.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert only(got, "COMMAND_ACK")[0].result == 4 and ap.mode == STABILIZE
    assert [(m.severity, m.text) for m in only(got, "STATUSTEXT")] == [
        (4, "Mode change to GUIDED failed: requires position")]
    assert only(g.send(mavlink.MAVLink_set_mode_message(1, 1, LOITER)), "STATUSTEXT")[0].text == \
        "Mode change to LOITER failed: requires position"
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, RTL) == 4 and ap.mode == STABILIZE
    assert g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 4  # takeoff only in GUIDED
    assert not ap.ekf_ok
    g.run(1.0)  # boot 2.2 s: the EKF uses GPS
    assert ap.ekf_ok
    got = g.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert only(got, "COMMAND_ACK")[0].result == 0
    assert [(h.base_mode, h.custom_mode) for h in only(got, "HEARTBEAT")] == [(217, GUIDED)]  # at once
    assert g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0 and not ap.armed
    # RTL and LAND cannot be armed in; LOITER can, once there is a position
    g.send(mavlink.MAVLink_set_mode_message(1, 1, RTL))
    assert _arm_texts(g) == (4, ["Arm: Mode not armable"])
    g.send(mavlink.MAVLink_set_mode_message(1, 1, LOITER))
    assert _arm_texts(g) == (0, []) and ap.armed and ap.mode == LOITER


def test_stabilize_armed_on_the_ground_disarms_after_disarm_delay() -> None:
    """The MAVSDK recording: armed in STABILIZE, GUIDED refused, "Disarming motors" 10 s later."""
    ap = make()
    g = Gcs(ap)
    g.run(1.2)
    assert _arm_texts(g) == (0, [])
    t_arm = g.t
    assert g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # again while armed: no new timer
    g.run(12.0, dt=0.02)
    t_dis = next(t for t, m in g.log if m.get_type() == "STATUSTEXT" and m.text == "Disarming motors")
    assert t_dis - t_arm == pytest.approx(10.0, abs=0.03) and not ap.armed
    assert [m.base_mode for t, m in g.log if m.get_type() == "HEARTBEAT" and t > t_dis][0] == 81


def test_force_arm_skips_the_checks() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(0.3)
    assert g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == 0 and ap.armed


def test_modes_set_mode_is_never_acked() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(0.1)
    got = g.send(mavlink.MAVLink_set_mode_message(1, 1, GUIDED))
    assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].custom_mode == GUIDED and got[0].base_mode == 89
    got = g.send(mavlink.MAVLink_set_mode_message(1, 1, 99))
    assert [(m.get_type(), m.text) for m in got] == [("STATUSTEXT", "No such mode 99")]
    got = g.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 99)
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "STATUSTEXT"] and got[0].result == 4
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 2) == 4  # ALT_HOLD: a real mode, not simulated
    assert "not simulated" in g.texts()[-1]
    for mode in (STABILIZE, LOITER, RTL, LAND, GUIDED):  # disarmed: every mode accepted (measured)
        assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, mode) == 0 and ap.mode == mode


@settings(max_examples=150, deadline=None)
@given(cmds=st.lists(st.tuples(
    st.sampled_from([16, 20, 21, 22, 31999, 176, 178, 192, 400, 410, 511, 512, 519, 520, 42428, 0, 65535]),
    st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=7, max_size=7)), min_size=1, max_size=25),
    t0=st.floats(0.0, 5.0))
def test_every_command_long_gets_exactly_one_ack(cmds, t0: float) -> None:
    ap = make()
    g = Gcs(ap)
    g.run(t0, dt=0.25)
    for command, params in cmds:
        got = g.cmd(command, *params, dt=0.01)
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        assert acks[0].result in (0, 1, 2, 3, 4) and acks[0].target_component == 191


def test_request_data_stream_legacy_groups() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(2.5)
    g.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1))
    g.run(2.0)
    n = len([1 for t, m in g.log if t > 2.5 and m.get_type() == "GLOBAL_POSITION_INT"])
    assert n == pytest.approx(8, abs=1) and "LOCAL_POSITION_NED" in g.types(2.5)
    g.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0))
    g.run(2.0)
    assert "GLOBAL_POSITION_INT" not in g.types(g.t - 1.9)


# --------------------------------------------------------------------------- flight
def test_limits_of_the_scenario_hold_in_flight() -> None:
    ap = make()
    g = fly_ready(ap)
    assert g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50_000) == 0
    target_global(g, 90.0, 90.0, 35.0)
    g.run(30.0)
    gp = [m for t, m in g.log if m.get_type() == "GLOBAL_POSITION_INT"]
    vh = np.array([math.hypot(m.vx, m.vy) / 100 for m in gp])
    vz = np.array([-m.vz / 100 for m in gp])
    assert vh.max() == pytest.approx(4.0, abs=0.05) and vh.max() <= 4.0 + 0.01  # (cm/s rounding)
    assert vz.max() <= 2.5 + 0.01
    tb = np.array([m.time_boot_ms for m in gp]) / 1000.0
    dv = np.diff(np.stack([[m.vx, m.vy, m.vz] for m in gp]) / 100.0, axis=0) / np.diff(tb)[:, None]
    assert np.linalg.norm(dv, axis=1).max() <= 2.5 + 0.3  # accel limit (+ cm/s rounding over 60 ms)
    assert ap.pos == pytest.approx([90.0, 90.0, 35.0], abs=0.05)


def test_position_target_is_held_without_resending() -> None:
    ap = make()
    g = fly_ready(ap)
    target_global(g, 50.0, 60.0, 20.0)
    g.run(90.0, dt=0.2)
    assert ap.pos == pytest.approx([50.0, 60.0, 20.0], abs=0.02) and ap.mode == GUIDED


def test_targets_outside_guided_are_ignored() -> None:
    ap = make()
    g = fly_ready(ap)
    g.send(mavlink.MAVLink_set_mode_message(1, 1, LOITER))
    assert target_global(g, 60.0, 60.0, 20.0) == []
    g.run(5.0)
    assert ap.pos[:2] == pytest.approx([30.0, 50.0], abs=0.1)


def test_velocity_target_stops_after_guid_timeout() -> None:
    ap = make()
    g = fly_ready(ap)
    mask = 0b0000_1111_1100_0111  # velocity only
    g.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                                  0, 0, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0))
    g.run(2.0)
    assert ap.copter.vel[1] == pytest.approx(1.0, abs=0.1)  # north
    g.run(3.0)
    assert abs(ap.copter.vel[1]) < 0.05  # GUID_TIMEOUT (3 s) without an update: stopped


def test_local_ned_target_is_relative_to_home() -> None:
    ap = make()
    g = fly_ready(ap)
    g.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3576,
                                                                  10.0, -5.0, -15.0, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run(15.0)
    assert ap.pos == pytest.approx([25.0, 60.0, 15.0], abs=0.05)  # home (30, 50): north +10, east -5


def test_do_reposition_command_int_like_mavsdk() -> None:
    ap = make()
    g = fly_ready(ap)
    g.send(mavlink.MAVLink_set_mode_message(1, 1, LOITER))
    lat, lon = FRAME.aoi_to_latlon_e7(40.0, 55.0)
    got = g.send(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION,
                                                     0, 0, 0, 1, 0, 0, lat, lon, 584.0 + 12.0))
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [0] and ap.mode == GUIDED
    g.run(15.0)
    assert ap.pos == pytest.approx([40.0, 55.0, 12.0], abs=0.05)


def test_geofence_stops_at_the_fence() -> None:
    ap = make(fence=(0.0, 0.0, 100.0, 100.0))
    assert ap.param("FENCE_ENABLE") == 1
    g = fly_ready(ap)
    got = target_global(g, 150.0, 50.0, 20.0)
    assert any(m.get_type() == "STATUSTEXT" and "fence" in m.text.lower() for m in got)
    g.run(40.0)
    assert ap.pos[0] == pytest.approx(98.0, abs=0.05) and ap.pos[1] == pytest.approx(50.0, abs=0.05)


def test_takeoff_spool_and_climb_match_the_measurement() -> None:
    ap = make(timing=BootTiming.scaled(2.0, 3.5), limits=CopterLimits())
    g = Gcs(ap)
    g.run(2.1)
    g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    t0 = g.t
    g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50_000)
    g.run(14.0)
    rel = [(t - t0, m.relative_alt / 1000) for t, m in g.log if m.get_type() == "GLOBAL_POSITION_INT"]
    assert next(t for t, a in rel if a > 0.5) == pytest.approx(4.5, abs=0.3)   # measured 4.5 s
    assert next(t for t, a in rel if a > 9.0) == pytest.approx(9.1, abs=1.2)   # measured 9.1 s
    assert rel[-1][1] == pytest.approx(10.0, abs=0.05)


def test_land_descends_at_land_speed_and_disarms_in_land() -> None:
    ap = make()
    g = fly_ready(ap, alt=10.0)
    t0 = g.t
    assert g.ack(mavlink.MAV_CMD_NAV_LAND) == 0 and ap.mode == LAND
    g.run(30.0, dt=0.1)
    ground = next(t for t, m in g.log
                  if t > t0 and m.get_type() == "STATUSTEXT" and m.text.startswith("SIM Hit ground"))
    assert ground - t0 == pytest.approx(20.5, abs=0.6)  # 10 m at LAND_SPEED 0.5 m/s: measured 20.5 s
    disarm = next(t for t, m in g.log if t > t0 and m.get_type() == "STATUSTEXT" and m.text == "Disarming motors")
    assert disarm - ground == pytest.approx(3.0, abs=0.2)
    assert not ap.armed and ap.mode == LAND  # the mode stays LAND (measured)


def test_rtl_climbs_returns_and_lands_at_home() -> None:
    ap = make()
    g = fly_ready(ap, alt=8.0)
    target_global(g, 60.0, 70.0, 8.0)
    g.run(15.0)
    assert g.ack(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    alts = []
    for _ in range(700):
        g.run(0.1)
        alts.append(ap.pos[2])
    assert max(alts) == pytest.approx(15.0, abs=0.6)  # RTL_ALT 15 m (the point mass overshoots a little)
    assert ap.pos[:2] == pytest.approx([30.0, 50.0], abs=0.3) and not ap.armed


def test_auto_disarm_on_the_ground() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(2.1)
    g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    g.run(9.5)
    assert ap.armed
    g.run(1.0)
    assert not ap.armed and "Disarming motors" in g.texts()  # DISARM_DELAY 10 s


# --------------------------------------------------------------------------- failsafe (measured)
def _beats(g: Gcs, seconds: float, sysid: int, compid: int) -> None:
    tx = mavlink.MAVLink(None, sysid, compid)
    end = g.t + seconds
    while g.t < end:
        (m,) = mavlink.MAVLink(None).parse_buffer(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(tx))
        g._recv(g.ap.handle(0, m, g.t))
        g.run(1.0)


def test_gcs_failsafe_off_by_default() -> None:
    ap = make()
    g = fly_ready(ap)
    _beats(g, 6.0, 255, 190)
    g.run(12.0)  # 12 s without any heartbeat (measured: nothing happened)
    assert ap.mode == GUIDED and ap.armed and not ap.failsafe_gcs and "GCS Failsafe" not in g.texts()


def test_companion_heartbeats_never_count() -> None:
    ap = make(params=(("FS_GCS_ENABLE", 1.0),))
    g = fly_ready(ap)
    _beats(g, 6.0, 1, 191)
    g.run(12.0)
    assert ap.mode == GUIDED and not ap.failsafe_gcs


def test_gcs_failsafe_goes_to_rtl_and_stays_there() -> None:
    ap = make(params=(("FS_GCS_ENABLE", 1.0),))
    g = fly_ready(ap)
    g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 1_000_000)
    _beats(g, 6.0, 255, 190)
    last_beat = g.t - 1.0
    g.run(8.0, dt=0.02)
    t_fs = next(t for t, m in g.log if m.get_type() == "STATUSTEXT" and m.text == "GCS Failsafe")
    assert t_fs - last_beat == pytest.approx(5.0, abs=0.06)  # FS_GCS_TIMEOUT (measured 5.05 s)
    assert ap.mode == RTL
    hb = [m for t, m in g.log if t > t_fs and m.get_type() == "HEARTBEAT"]
    assert hb and all(m.system_status == 5 and m.custom_mode == RTL for m in hb)
    _beats(g, 2.0, 255, 190)
    assert "GCS Failsafe Cleared" in g.texts() and ap.mode == RTL  # cleared: the mode stays RTL


def test_gcs_failsafe_land_option() -> None:
    ap = make(params=(("FS_GCS_ENABLE", 5.0),))
    g = fly_ready(ap)
    _beats(g, 3.0, 255, 190)
    g.run(7.0)
    assert ap.mode == LAND


# --------------------------------------------------------------------------- parameters, mission, misc
def test_parameters_read_list_set() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(0.1)
    (pv,) = only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1)), "PARAM_VALUE")
    assert (pv.param_value, pv.param_type, pv.param_index) == (400.0, 9, 65535)  # the scenario's 4 m/s
    assert only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)), "PARAM_VALUE") == []
    allp = only(g.send(mavlink.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    assert [p.param_index for p in allp] == list(range(len(ap.params)))
    assert all(p.param_count == len(ap.params) for p in allp)
    (one,) = only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 3)), "PARAM_VALUE")
    assert one.param_index == 3 and one.param_id == allp[3].param_id
    (pv,) = only(g.send(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 200.0, 9)), "PARAM_VALUE")
    assert pv.param_value == 200.0
    (pv,) = only(g.send(mavlink.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1.7, 2)), "PARAM_VALUE")
    assert pv.param_value == 2.0  # an INT8 parameter
    fly = fly_ready(ap)
    target_global(fly, 80.0, 50.0, 20.0)
    fly.run(8.0)
    assert ap.copter.speed_xy <= 2.0 + 1e-6


def test_mission_protocol_empty_mission() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(1.5)
    (c,) = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert c.get_type() == "MISSION_COUNT" and c.count == 1  # item 0 is home, as ArduPilot keeps it
    (it,) = g.send(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0))
    assert it.get_type() == "MISSION_ITEM_INT" and (it.x, it.y) == tuple(FRAME.aoi_to_latlon_e7(30.0, 50.0))
    (bad,) = g.send(mavlink.MAVLink_mission_request_int_message(1, 1, 5, 0))
    assert bad.get_type() == "MISSION_ACK" and bad.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    (c,) = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, 1))
    assert c.count == 0  # no fence items
    (a,) = g.send(mavlink.MAVLink_mission_count_message(1, 1, 0, 0))
    assert a.get_type() == "MISSION_ACK" and a.type == 0
    (r,) = g.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0
    item = [0, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0]
    (r,) = g.send(mavlink.MAVLink_mission_item_int_message(1, 1, *item[2:]))
    assert r.seq == 1
    item[2] = 1
    (a,) = g.send(mavlink.MAVLink_mission_item_int_message(1, 1, *item[2:]))
    assert a.get_type() == "MISSION_ACK" and a.type == 0 and len(ap.mission) == 1
    (a,) = g.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert a.type == 0 and ap.mission == []


def test_timesync_reply_and_autopilot_version() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(1.0)
    (ts,) = g.send(mavlink.MAVLink_timesync_message(0, 12345))
    assert ts.ts1 == 12345 and ts.tc1 == pytest.approx(1.0e9, rel=0.01)
    got = g.cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
    assert [m.get_type() for m in got] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    got = g.cmd(mavlink.MAV_CMD_DO_SEND_BANNER)
    assert got[0].text.startswith("ArduCopter V4.7.0-dev") and got[-1].get_type() == "COMMAND_ACK"


# --------------------------------------------------------------------------- the server on real sockets
class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_speedup_scales_the_boot_clock() -> None:
    clock = FakeClock()
    srv = AutopilotServer(make(), None, speedup=10.0, clock=clock)
    clock.t += 0.5
    assert srv.sim_time() == pytest.approx(5.0)
    with pytest.raises(AutopilotError) as exc:
        AutopilotServer(make(), None, speedup=0.0)
    assert isinstance(exc.value, MttError) and exc.value.field == "--speedup" and exc.value.value == 0.0


def _client(port: int, key: bytes | None = None, link_id: int = 0, compid: int = 190):
    s = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    mav = mavlink.MAVLink(None, 255, compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return s, mav


def _pump(srv: AutopilotServer, socks, seconds: float) -> dict:
    got = {id(s): [] for s, _ in socks}
    end = time.monotonic() + seconds
    for s, _ in socks:
        s.setblocking(False)
    while time.monotonic() < end:
        srv.poll(0.01)
        for s, mav in socks:
            try:
                data = s.recv(65536)
            except BlockingIOError:
                continue
            got[id(s)] += [m for m in (mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
    return got


def test_server_serves_several_clients_each_with_its_own_streams() -> None:
    srv = AutopilotServer(make(), ("127.0.0.1", 0), speedup=5.0)
    port = srv.address[1]
    a, b = _client(port), _client(port)
    try:
        _pump(srv, [a, b], 0.2)
        a[0].sendall(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 33, 100_000, 0, 0, 0, 0, 0).pack(a[1]))
        got = _pump(srv, [a, b], 1.0)
        ta = [m.get_type() for m in got[id(a[0])]]
        tb = [m.get_type() for m in got[id(b[0])]]
        assert "COMMAND_ACK" in ta and "COMMAND_ACK" not in tb  # the ACK goes to the asker only
        assert ta.count("GLOBAL_POSITION_INT") >= 40 and "GLOBAL_POSITION_INT" not in tb  # 10 Hz sim * 5
        assert ta.count("HEARTBEAT") >= 4 and tb.count("HEARTBEAT") >= 4  # heartbeats to everyone
    finally:
        a[0].close()
        b[0].close()
        srv.close()


def test_server_signing_accepts_signed_rejects_unsigned() -> None:
    key = bytes(range(100, 132))
    srv = AutopilotServer(make(), ("127.0.0.1", 0), speedup=5.0, signing_key=key)
    port = srv.address[1]
    signed, plain = _client(port, key, link_id=5), _client(port)
    verify = mavlink.MAVLink(None, 255, 0)
    verify.signing.secret_key = key
    verify.robust_parsing = True
    try:
        _pump(srv, [signed, plain], 0.2)
        for s, mav in (signed, plain):
            s.sendall(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav))
        got = _pump(srv, [signed, plain], 0.5)
        assert "AUTOPILOT_VERSION" in [m.get_type() for m in got[id(signed[0])]]
        assert "AUTOPILOT_VERSION" not in [m.get_type() for m in got[id(plain[0])]]
        assert srv.rejected >= 1
        # and everything the autopilot sends is signed (checked with the key)
        hb = next(m for m in got[id(signed[0])] if m.get_type() == "HEARTBEAT")
        assert hb.get_signed()
    finally:
        signed[0].close()
        plain[0].close()
        srv.close()


def test_server_udp_out_like_sitl() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    srv = AutopilotServer(make(), None, outs=(rx.getsockname(),), speedup=5.0)
    mav = mavlink.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    got: list = []
    src = None
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end and "HEARTBEAT" not in [m.get_type() for m in got]:
            srv.poll(0.01)
            try:
                data, src = rx.recvfrom(65536)
                got += mav.parse_buffer(data) or []
            except BlockingIOError:
                pass
        assert "HEARTBEAT" in [m.get_type() for m in got]  # unasked, to the --out peer (boot texts first)
        rx.sendto(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav), src)
        types: list = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end and "COMMAND_ACK" not in types:
            srv.poll(0.01)
            try:
                data, _ = rx.recvfrom(65536)
                types += [m.get_type() for m in mav.parse_buffer(data) or []]
            except BlockingIOError:
                pass
        assert "AUTOPILOT_VERSION" in types and "COMMAND_ACK" in types
    finally:
        srv.close()
        rx.close()


# --------------------------------------------------------------------------- the shell
def _run_cli(*argv: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim.autopilot", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("argv, needle", [
    (["--id", "0", "--signing-key", "/nonexistent/key"], "no such file"),
    (["--id", "0", "--listen", "tcp:127.0.0.1:99999"], "--listen"),
    (["--id", "0", "--scenario", str(PAPER)], "is a UGV"),
    (["--id", "-3"], "--id"),
    (["--id", "0", "--speedup", "0"], "--speedup"),
    (["--id", "0", "--param", "NOPE=1"], "unknown parameter"),
])
def test_cli_bad_input_is_one_line(argv, needle) -> None:
    r = _run_cli(*argv)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_cli_port_in_use_is_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = _run_cli("--id", "0", "--listen", f"tcp:127.0.0.1:{port}")
    assert r.returncode == 2 and "--listen" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture
def autopilot_process():
    """``python -m sim.autopilot --id 6 --scenario paper.toml`` on a free port, speedup 4."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "6", "--scenario", str(PAPER),
                          "--listen", f"tcp:127.0.0.1:{port}", "--speedup", "4"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = p.stdout.readline()
        assert "listening on" in line, line
        yield port
    finally:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_pymavlink_mavutil_ground_station(autopilot_process: int) -> None:
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{autopilot_process}", source_system=255)
    try:
        hb = m.wait_heartbeat(timeout=5)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and m.flightmode == "STABILIZE"
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 100_000, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 242, 500_000, 0, 0, 0, 0, 0)
        home = m.recv_match(type="HOME_POSITION", blocking=True, timeout=5)
        assert home is not None and (home.latitude, home.longitude) == tuple(
            GeoFrame(-35.363261, 149.165230, 584.0).aoi_to_latlon_e7(30.0, 50.0))  # paper.toml UAV 6
        m.set_mode("GUIDED")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            m.arducopter_arm()
            ack = m.recv_match(type="COMMAND_ACK", condition="COMMAND_ACK.command==400", blocking=True, timeout=2)
            if ack is not None and ack.result == 0:
                break
            time.sleep(0.2)
        m.motors_armed_wait()
        assert m.flightmode == "GUIDED"
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10)
        ack = m.recv_match(type="COMMAND_ACK", condition="COMMAND_ACK.command==22", blocking=True, timeout=3)
        assert ack is not None and ack.result == 0
        pos = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            pos = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
            if pos is not None and pos.relative_alt > 9500:
                break
        assert pos is not None and pos.relative_alt > 9500
        lat, lon = GeoFrame(-35.363261, 149.165230, 584.0).aoi_to_latlon_e7(40.0, 60.0)
        m.mav.set_position_target_global_int_send(0, 1, 1, 6, 3576, lat, lon, 10.0, 0, 0, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            pos = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
            if pos is not None and abs(pos.lat - lat) < 20 and abs(pos.lon - lon) < 20:
                break
        assert abs(pos.lat - lat) < 20 and abs(pos.lon - lon) < 20
    finally:
        m.close()


def test_mavsdk_flies_the_simulated_autopilot(autopilot_process: int) -> None:
    """MAVSDK 4.x native binding (no mavsdk_server): connect, see it, position + home, arm, take off, go."""
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    # optional test dependency, imported after importorskip on purpose
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: PLC0415

    frame = GeoFrame(-35.363261, 149.165230, 584.0)

    async def fly() -> dict:
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        out: dict = {}
        async with mavsdk.Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"tcpout://127.0.0.1:{autopilot_process}")
            system = await drone.first_autopilot(timeout_s=10.0)
            assert system is not None
            out["autopilot"] = await system.autopilot_type()
            tel, act = TelemetryAsync(system), ActionAsync(system)
            # ArduCopter streams nothing unasked (measured): MAVSDK has to ask for its rates
            await tel.set_rate_position(10.0)
            await tel.set_rate_home(2.0)
            async for p in tel.subscribe_position():
                if p.latitude_deg != 0:
                    break
            async for h in tel.subscribe_home():
                out["home"] = (h.latitude_deg, h.longitude_deg)
                break
            await act.set_takeoff_altitude(10.0)
            # as the recorded MAVSDK client did: "arm, then take off", retried. Arming in STABILIZE
            # passes before the EKF uses GPS, the switch to GUIDED inside takeoff() does not (measured)
            for attempt in range(40):
                try:
                    await act.arm()
                    await act.takeoff()
                    break
                except Exception:  # noqa: BLE001 - mavsdk's ActionError while the EKF settles
                    if attempt == 39:
                        raise
                    await asyncio.sleep(0.25)
            async for p in tel.subscribe_position():
                if p.relative_altitude_m > 9.0:
                    break
            lat, lon, _ = frame.aoi_to_wgs84(45.0, 60.0, 0.0)
            await act.goto_location(float(lat), float(lon), frame.alt_m + 10.0, 0.0)  # AMSL
            t0 = time.monotonic()
            async for p in tel.subscribe_position():
                x, y = frame.latlon_e7_to_aoi(round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7))
                if math.hypot(x - 45.0, y - 60.0) < 0.5 or time.monotonic() - t0 > 15:
                    out["end"] = (float(x), float(y), p.relative_altitude_m)
                    break
            out["mode"] = str(await tel.flight_mode())
        return out

    out = asyncio.run(asyncio.wait_for(fly(), 45.0))
    home = frame.aoi_to_wgs84(30.0, 50.0, 0.0)
    assert out["home"] == pytest.approx((home[0], home[1]), abs=1e-6)
    assert out["end"] == pytest.approx((45.0, 60.0, 10.0), abs=0.5)
    assert out["autopilot"] == mavsdk.Autopilot.ARDUPILOT  # from HEARTBEAT.autopilot 3
