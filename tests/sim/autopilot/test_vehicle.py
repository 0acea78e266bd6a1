"""The vehicle (sim.autopilot.vehicle): arming and mode rules, flight, landing, failsafes (as measured)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.autopilot import (  # noqa: E402
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
    BootTiming,
)
from sim.copter import CopterLimits  # noqa: E402

from .helpers import FRAME, Gcs, fly_ready, make, only, target_global  # noqa: E402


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
