"""The ArduRover personality of the simulated autopilot against the measured ArduRover SITL.

In process, real packed MAVLink frames both ways (tests/sim/autopilot/helpers.Gcs), figures
from the notes and the recording of a real rover-skid SITL (WP_SPEED 3, WP_RADIUS 3).
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.frames import GeoFrame  # noqa: E402
from protocol.scenario import load  # noqa: E402
from sim.autopilot.config import AutopilotConfig, BootTiming  # noqa: E402
from sim.autopilot.rover import GUIDED, HOLD, MANUAL, RTL, RoverAutopilot  # noqa: E402
from sim.rover import RoverLimits, SkidRover  # noqa: E402
from tests.sim.autopilot.helpers import FRAME, ROOT, Gcs, only  # noqa: E402

M = mavlink
FAST = BootTiming.scaled(2.0, 1.0)


def make(**kw) -> RoverAutopilot:
    base = dict(frame=FRAME, start_x_m=0.0, start_y_m=0.0, timing=FAST, fence=(-100.0, -100.0, 100.0, 100.0))
    base.update(kw)
    ap = RoverAutopilot(AutopilotConfig(**base))
    ap.add_link(0)
    return ap


def ready(ap: RoverAutopilot) -> Gcs:
    g = Gcs(ap)
    g.run(2.1)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    return g


def target(g: Gcs, north: float, east: float, mask: int = 0x0DF8) -> list:
    lat, lon = FRAME.aoi_to_latlon_e7(east, north)
    return g.send(M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, mask, lat, lon, 0.0,
                                                                    0, 0, 0, 0, 0, 0, 0, 0))


def test_heartbeat_modes_and_status_as_measured() -> None:
    ap = make()
    g = Gcs(ap)
    hb = only(g.run(0.05), "HEARTBEAT")[0]
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (10, 3, 16, 2)  # INITIALISING
    g.run(2.0)
    hb = only(g.run(1.0), "HEARTBEAT")[-1]
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (MANUAL, 65, 4)  # ACTIVE although disarmed
    got = g.cmd(M.MAV_CMD_DO_SET_MODE, 1, HOLD)
    assert [m.result for m in only(got, "COMMAND_ACK")] == [0]
    assert [(m.custom_mode, m.base_mode, m.system_status) for m in only(got, "HEARTBEAT")] == [(HOLD, 1, 3)]
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, 2) == 4 and "No such mode 2" in g.texts()
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0 and "Throttle armed" in g.texts()
    hb = only(g.run(1.0), "HEARTBEAT")[-1]
    assert (hb.custom_mode, hb.base_mode) == (GUIDED, 137)
    # no takeoff on a rover, armed or not; and no auto-disarm (30 s armed, idle)
    assert g.ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_UNSUPPORTED
    g.run(30.0, dt=0.5)
    assert ap.armed and ap.mode == GUIDED
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0 and "Throttle disarmed" in g.texts()
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, RTL) == 0
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 4 and "Arm: Mode not armable" in g.texts()
    # SET_MODE is never acknowledged
    got = g.send(M.MAVLink_set_mode_message(1, 1, HOLD))
    assert not only(got, "COMMAND_ACK") and ap.mode == HOLD


def test_streams_at_1hz_unasked_and_set_message_interval() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(12.0)
    n = sum(1 for t, m in g.log if 2.0 <= t < 12.0 and m.get_type() == "GLOBAL_POSITION_INT")
    assert 9 <= n <= 11
    assert "NAV_CONTROLLER_OUTPUT" not in g.types() and "POSITION_TARGET_GLOBAL_INT" not in g.types()  # MANUAL
    assert g.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000) == 0
    t0 = g.t
    g.run(2.0)
    assert sum(1 for t, m in g.log if t >= t0 and m.get_type() == "GLOBAL_POSITION_INT") >= 19


def test_position_target_needs_an_acceleration_ignore_bit() -> None:
    ap = make()
    g = ready(ap)
    got = target(g, 30.0, 0.0, mask=0x0C38)
    texts = [m for m in only(got, "STATUSTEXT")]
    assert [(m.chunk_seq, m.id != 0) for m in texts] == [(0, True), (1, True)]
    whole = "".join(m.text for m in texts)
    assert whole == "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask"
    assert ap.target is None
    target(g, 30.0, 0.0, mask=0x0D38)   # bit 8 alone: dropped too
    assert ap.target is None
    assert not only(target(g, 30.0, 0.0, mask=0x0C78), "STATUSTEXT") and ap.target is not None  # bit 6: taken


def test_targets_in_hold_are_ignored_and_change_speed_refused() -> None:
    ap = make()
    g = ready(ap)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, HOLD) == 0
    assert g.ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2, -1) == M.MAV_RESULT_FAILED
    target(g, 30.0, 0.0)
    g.run(5.0)
    assert ap.target is None and math.hypot(ap.pos[0], ap.pos[1]) < 0.01


def test_first_leg_accelerates_cruises_and_brakes_like_the_recording() -> None:
    ap = make()
    g = ready(ap)
    target(g, 30.0, 0.0)
    speeds, reached_t, within_t, brake_from = [], None, None, None
    while g.t < 25.0 and reached_t is None:
        got = g.run(0.1, dt=0.1)
        v = ap.rover.speed_mps
        d = math.hypot(ap.pos[0], 30.0 - ap.pos[1])
        speeds.append(v)
        if brake_from is None and len(speeds) > 5 and v < max(speeds) - 0.02:
            brake_from = d
        if within_t is None and d <= 3.0:
            within_t = g.t
        if only(got, "MISSION_ITEM_REACHED"):
            reached_t = g.t
    assert max(speeds) == pytest.approx(3.0, abs=0.02)                 # WP_SPEED
    assert brake_from == pytest.approx(7.8, abs=0.6)                    # recorded: braking from 7.8 m
    assert within_t - 2.1 == pytest.approx(11.48, abs=1.0)              # recorded: within 3 m at 11.48 s
    assert reached_t is not None and math.hypot(ap.pos[0], 30.0 - ap.pos[1]) < 0.5  # stops at the point


def test_sharp_turn_stops_and_pivots_a_gentle_one_does_not() -> None:
    r = SkidRover(limits=RoverLimits())
    legs = [(0.0, 30.0), (25.0, 50.0), (50.0, 30.0)]   # (east, north): turns of 51 and 78 degrees
    i, t, dt = 0, 0.0, 0.02
    min_speed_leg2, stopped_leg3, pivot_rates = 9.0, False, []
    while t < 60.0:
        tgt = np.array(legs[i])
        r.step(dt, target=tgt, speed_mps=3.0)
        t += dt
        d = math.hypot(*(tgt - r.pos[:2]))
        if i == 1 and d < 25:
            min_speed_leg2 = min(min_speed_leg2, r.speed_mps)
        if i == 2:
            stopped_leg3 |= r.speed_mps == 0.0
            pivot_rates.append(abs(r.yaw_rate_radps) if r.speed_mps == 0.0 else 0.0)
            if d < 3.0:
                break
        if d < 3.0 and i < 2:   # the next target when within WP_RADIUS, as the recording's script did
            i += 1
    assert min_speed_leg2 > 1.2                  # 51 deg: slowed (recorded 1.59 m/s), never stopped
    assert stopped_leg3                           # 78 deg > WP_PIVOT_ANGLE: a stop and a pivot
    assert max(pivot_rates) == pytest.approx(math.radians(60), rel=0.05)  # WP_PIVOT_RATE (recorded peak 62)


def test_change_speed_holds_across_targets_and_is_lost_on_reentering_guided() -> None:
    ap = make()
    g = ready(ap)
    assert g.ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, 4, -1) == 0
    target(g, 60.0, 0.0)
    g.run(8.0)
    assert ap.rover.speed_mps == pytest.approx(4.0, abs=0.05)
    target(g, 0.0, 60.0)   # a new target: the speed stays
    assert ap.speed_override == 4.0
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, HOLD) == 0
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
    assert ap.speed_override is None
    target(g, 60.0, 0.0)
    g.run(12.0)
    assert max(ap.rover.speed_mps, 0) <= 3.0 + 1e-6


def test_velocity_target_clipped_and_times_out_after_3_s() -> None:
    ap = make()
    g = ready(ap)
    for _ in range(8):  # 5 m/s north at 2 Hz: clipped to WP_SPEED
        g.send(M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 0x0DC7, 0, 0, 0, 5.0, 0, 0,
                                                                0, 0, 0, 0, 0))
        g.run(0.5)
    assert ap.rover.speed_mps == pytest.approx(3.0, abs=0.05)
    t_last = g.t - 0.5   # the last target was sent before the last half second
    g.run(3.5)
    (when,) = [t for t, m in g.log if m.get_type() == "STATUSTEXT" and "target not received" in m.text]
    assert when - t_last == pytest.approx(3.0, abs=0.1)
    g.run(5.0)
    assert ap.rover.speed_mps < 0.05 and ap.armed and ap.mode == GUIDED


def test_do_reposition_needs_the_mode_flag_outside_guided() -> None:
    ap = make()
    g = ready(ap)
    assert g.ack(M.MAV_CMD_DO_SET_MODE, 1, HOLD) == 0
    lat, lon = FRAME.aoi_to_latlon_e7(0.0, 20.0)

    def repo(flags: float) -> int:
        got = g.send(M.MAVLink_command_int_message(1, 1, 6, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, 0,
                                                   lat, lon, 0))
        return only(got, "COMMAND_ACK")[0].result

    assert repo(0) == M.MAV_RESULT_DENIED and ap.mode == HOLD
    assert repo(1) == 0 and ap.mode == GUIDED
    g.run(15.0)
    assert math.hypot(ap.pos[0], ap.pos[1] - 20.0) < 3.0


def test_obstacles_stop_the_rover() -> None:
    wall = ((-5.0, 10.0), (5.0, 10.0), (5.0, 12.0), (-5.0, 12.0))
    ap = make(obstacles=(wall,), footprint_m=0.5)
    g = ready(ap)
    target(g, 30.0, 0.0)
    g.run(20.0)
    assert ap.pos[1] < 10.0 - 0.4 and ap.rover.collisions > 0   # it drove into the wall and stopped there


def test_shell_serves_a_rover_over_tcp_with_unasked_telemetry() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    small = ROOT / "deploy" / "scenarios" / "small.toml"
    ap = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "0", "--scenario", str(small),
                           "--personality", "ardurover", "--listen", f"tcp:127.0.0.1:{port}", "--sysid", "3",
                           "--speedup", "4"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert "ArduRover sysid 3 listening on tcp:127.0.0.1:" in (ap.stdout.readline() or "")
        c = socket.create_connection(("127.0.0.1", port), timeout=5)
        c.settimeout(0.5)
        rx = M.MAVLink(None)
        rx.robust_parsing = True
        got: list = []
        end = time.monotonic() + 2.5   # 10 s of the rover's clock at --speedup 4
        while time.monotonic() < end:
            try:
                got += [m for m in rx.parse_buffer(c.recv(65536)) or [] if m.get_type() != "BAD_DATA"]
            except TimeoutError:
                pass
        c.close()
        hbs = only(got, "HEARTBEAT")
        assert hbs and {(m.type, m.autopilot, m.get_srcSystem()) for m in hbs} == {(10, 3, 3)}
        pos = [m for m in only(got, "GLOBAL_POSITION_INT") if m.lat != 0]
        assert pos   # streamed without being asked
        sc = load(small)
        ex, ey = GeoFrame.from_origin(sc.aoi.origin).latlon_e7_to_aoi(pos[-1].lat, pos[-1].lon)
        assert math.hypot(ex - sc.sensor(0).x_m, ey - sc.sensor(0).y_m) < 0.5   # at the scenario UGV's start
    finally:
        ap.terminate()
        ap.wait(10)
