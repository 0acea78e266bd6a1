"""ArduPilot's two personalities the fleet uses: ArduCopter (UAVs) and ArduRover (UGVs).

Same firmware family, same wire habits (TCP 5760 + 10 i, SET_MODE never ACKed, one ACK per
command, nothing streams from ArduCopter until asked), different tables: mode numbers
(4 is GUIDED on a copter, HOLD on a rover; rover GUIDED is 15), take-off (a rover has
none: NAV_TAKEOFF is UNSUPPORTED), the target's type mask (a rover drops a target whose
acceleration bits are clear), speed (DO_CHANGE_SPEED is lost when a rover re-enters
GUIDED) and self-disarm (a copter after DISARM_DELAY 10 s, a rover never). Measured on
SITL 4.7.0-dev 90700977 (tests/data/ardupilot, tests/data/ardurover).
"""

from __future__ import annotations

import math

from bridge.autopilots.base import (
    GOTO_POSITION_TARGET,
    TAKEOFF_NAV_RELATIVE,
    TAKEOFF_NONE,
    Driving,
    Personality,
)
from protocol import ardupilot as ac
from protocol import autopilots as ap

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
#: position only: velocity (0x38), acceleration (0x1C0), yaw (0x400) and yaw rate (0x800) ignored.
#: ArduRover needs bit 6 or 7 set ("set ACC_IGNORE in mask", measured); ArduCopter takes it too.
TYPE_MASK_POSITION_ONLY = 0x0DF8

MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_ATTITUDE, MSG_GLOBAL_POSITION_INT = 1, 24, 30, 33
MSG_HOME_POSITION, MSG_EXTENDED_SYS_STATE = 242, 245

#: ArduCopter streams nothing until asked (measured): everything the node uses
COPTER_STREAMS_US: tuple[tuple[int, int], ...] = (
    (MSG_GLOBAL_POSITION_INT, 100_000),   # the pose: 10 Hz
    (MSG_ATTITUDE, 100_000),              # heading: 10 Hz
    (MSG_HOME_POSITION, 1_000_000),
    (MSG_SYS_STATUS, 1_000_000),
    (MSG_EXTENDED_SYS_STATE, 1_000_000),
    (MSG_GPS_RAW_INT, 1_000_000),
)

#: ArduRover streams 24 messages at 1 Hz unasked; the node asks for the recorded companion's rates,
#: each granted (ACK 0) and measured as asked: the pose at 10 Hz, SYS_STATUS 2 Hz, ATTITUDE 5 Hz, home 1 Hz
ROVER_STREAMS_US: tuple[tuple[int, int], ...] = (
    (MSG_GLOBAL_POSITION_INT, 100_000),
    (MSG_SYS_STATUS, 500_000),
    (MSG_ATTITUDE, 200_000),
    (MSG_HOME_POSITION, 1_000_000),
)


def _sitl_tcp(instance: int) -> str:
    return f"tcp:127.0.0.1:{ac.sitl_port(instance)}"


ARDUCOPTER = Personality(
    name="ArduCopter", family="ardupilot", autopilot=ap.MAV_AUTOPILOT_ARDUPILOTMEGA,
    mav_types=ap.MULTIROTOR_TYPES, platform="uav",
    guided_mode=ac.GUIDED, guided_name="GUIDED", mode_command=(1.0, float(ac.GUIDED), 0.0), set_mode_fallback=True,
    mode_names=ac.mode_name,
    takeoff=TAKEOFF_NAV_RELATIVE, go_to=GOTO_POSITION_TARGET,
    target_frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, target_type_mask=TYPE_MASK_POSITION_ONLY, altitude_amsl=False,
    resend_period_s=None, setpoints_before_mode_s=0.0,
    stream_intervals_us=COPTER_STREAMS_US, legacy_streams=True,
    arm_needs_prearm_bit=False,       # no signal to wait for: arm at 1 Hz through "Arm: ..." refusals
    self_disarm_s=10.0,               # DISARM_DELAY
    heartbeat_type=MAV_TYPE_ONBOARD_CONTROLLER, speed_after_guided=False,
    default_master=_sitl_tcp,
    notes="GUIDED 4; NAV_TAKEOFF p7 above home; one position target is held; nothing streams unasked",
)

ARDUROVER = Personality(
    name="ArduRover", family="ardupilot", autopilot=ap.MAV_AUTOPILOT_ARDUPILOTMEGA,
    mav_types=ap.GROUND_TYPES, platform="ugv",
    guided_mode=ap.ROVER_GUIDED, guided_name="GUIDED", mode_command=(1.0, float(ap.ROVER_GUIDED), 0.0),
    set_mode_fallback=True, mode_names=ap.rover_mode_name,
    takeoff=TAKEOFF_NONE, go_to=GOTO_POSITION_TARGET,
    target_frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, target_type_mask=TYPE_MASK_POSITION_ONLY, altitude_amsl=False,
    resend_period_s=0.0,              # "send each target once": no timeout for position targets (measured)
    setpoints_before_mode_s=0.0,
    stream_intervals_us=ROVER_STREAMS_US, legacy_streams=True,
    arm_needs_prearm_bit=False,       # system_status is ACTIVE while disarmed: no readiness signal
    self_disarm_s=None,               # never (30 s armed idle in GUIDED, measured)
    heartbeat_type=MAV_TYPE_ONBOARD_CONTROLLER, speed_after_guided=True,
    driving=Driving(cruise_mps=3.0, brake_mps2=0.58, reaction_s=0.5, pivot_angle_rad=math.radians(60.0),
                    reach_radius_m=3.0),
    default_master=_sitl_tcp,
    notes="GUIDED 15 (4 is HOLD); no takeoff; acceleration bits masked; every target a stop point",
)
