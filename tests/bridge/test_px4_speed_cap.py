"""A UAV on PX4 is held to the scenario's v_max: the bridge sets MPC_XY_VEL_MAX, the simulated PX4 obeys it.

Measured on PX4 SIH (tests/data/px4 and its README): an OFFBOARD position setpoint is flown at
MPC_XY_VEL_MAX (a 40 m jump: POSITION_TARGET_LOCAL_NED vx 12.0, the stock value, peak 9.2-9.5 m/s), and a
REAL32 PARAM_SET of a FLOAT parameter is stored and echoed. The real BridgeNode flies a simulated PX4 in
process over packed MAVLink frames (bench/_mavlink_loop.py): handshake, parameters, OFFBOARD, arm (the
take-off), then a 60 m leg; the largest ground speed is read from the vehicle and from the bridge's poses.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

from bench._mavlink_loop import InProcessLink  # noqa: E402
from bridge import node as bn  # noqa: E402
from bridge.autopilots.px4 import PX4_MULTICOPTER  # noqa: E402
from sim.autopilot.config import AutopilotConfig, BootTiming  # noqa: E402
from sim.autopilot.px4 import Px4Autopilot  # noqa: E402
from sim.copter import CopterLimits  # noqa: E402
from tests.sim.autopilot.helpers import FRAME  # noqa: E402

V_MAX = 4.0   # paper.toml's UAVs


def fly(speed_cap_mps: float | None, leg_m: float = 60.0) -> tuple[float, float, Px4Autopilot]:
    """(largest true ground speed, largest reported pose speed) over a ``leg_m`` leg at 20 m."""
    ap = Px4Autopilot(AutopilotConfig(frame=FRAME, start_x_m=10.0, start_y_m=10.0, timing=BootTiming.px4(),
                                      limits=CopterLimits(v_max_mps=V_MAX, climb_rate_mps=3.0, accel_max_mps2=3.0)))
    node = bn.BridgeNode(bn.BridgeConfig(sensor_id=6, frame=FRAME, altitude_m=20.0, autopilot="px4",
                                         speed_cap_mps=speed_cap_mps), 0.0)
    link = InProcessLink(node, ap)
    link.start(0.0)
    t, planned, v_true, v_pose = 0.0, False, 0.0, 0.0
    while t < 60.0:
        t = round(t + 0.02, 9)
        link.advance(t)
        if not planned and node.airborne:
            link.plan([(10.0 + leg_m, 10.0)], t, alt_m=20.0)
            planned = True
        v_true = max(v_true, math.hypot(ap.copter.vel[0], ap.copter.vel[1]))
        v_pose = max(v_pose, node.speed_mps)
        if planned and abs(ap.pos[0] - (10.0 + leg_m)) < 0.5 and math.hypot(*ap.copter.vel[:2]) < 0.1:
            break
    assert planned and abs(ap.pos[0] - (10.0 + leg_m)) < 1.5, (t, ap.pos)   # it got there
    return v_true, v_pose, ap


def test_the_px4_personality_caps_the_speed_by_mpc_xy_vel_max() -> None:
    sp = PX4_MULTICOPTER.speed_param
    assert sp is not None and sp.name == "MPC_XY_VEL_MAX" and sp.param_type == 9   # a FLOAT: REAL32
    s = sp.setting(4.2)
    assert s.matches(4.199999809265137, 9) and not s.matches(4.2, 6)   # echoed as float32, type must match


def test_px4_flight_is_held_to_v_max() -> None:
    v_true, v_pose, ap = fly(V_MAX)
    assert ap.param("MPC_XY_VEL_MAX") == V_MAX                    # set by the bridge at link-up
    assert v_true <= V_MAX + 0.05 and v_pose <= V_MAX + 0.1       # the pose is the reported GLOBAL_POSITION_INT
    assert v_true > V_MAX - 0.3                                   # and it did fly at it


def test_without_the_cap_the_simulated_px4_flies_at_its_stock_speed() -> None:
    v_true, _v_pose, ap = fly(None)
    assert ap.param("MPC_XY_VEL_MAX") == 12.0                     # the stock value, read on the real PX4
    assert v_true > V_MAX + 1.0                                   # 60 m at 3 m/s/s: well over 4 m/s
