"""PX4's multicopter personality, as measured on PX4 SITL (SIH, main d35c5f4a; tests/data/px4).

Everything differs from ArduPilot: ``custom_mode`` is main/sub mode bytes (OFFBOARD is
``0x00060000``; ArduCopter's GUIDED number 4 is AUTO.MISSION here); guided flight is
OFFBOARD, which needs a setpoint stream (a gap over 1.0 s fails over, and PX4 returns by
itself when the stream resumes); altitudes are AMSL; the onboard link is UDP, PX4 talking
first from 14580 + i to 14540 + i; ~405 messages/s arrive unasked and REQUEST_DATA_STREAM is
ignored; STATUSTEXT reaches only a link whose HEARTBEAT is type 6 (GCS); commands to system 0
are dropped; INT32 parameters travel bytewise with param_type 6; armed on the ground without
a climb it disarms itself after ~11 s.

The go-to mechanism is the OFFBOARD stream, not DO_REPOSITION (docs/autopilots.md says why):
the take-off is arming in OFFBOARD under a setpoint at altitude (no AMSL NAV_TAKEOFF, no
11-s self-disarm window), a re-plan is the next setpoint rather than a command round trip,
and the stream is the companion's liveness: if the bridge stops, PX4 leaves OFFBOARD by
itself within 1.02 s. The bridge sets COM_OBL_RC_ACT to 5 (Hold) so that this fall-back holds
position instead of the stock POSCTL, which sinks without sticks (measured).

Speed: an OFFBOARD position setpoint is flown at MPC_XY_VEL_MAX (measured: a 40 m jump, PX4's
POSITION_TARGET_LOCAL_NED asked for vx 12.0 = the stock MPC_XY_VEL_MAX, 9.2-9.5 m/s peak), not at
MPC_XY_CRUISE (5, DO_REPOSITION's 4.8 m/s). So the bridge caps the UAV at the scenario's v_max by
setting MPC_XY_VEL_MAX (a FLOAT: REAL32, echoed as such; MAVSDK's REAL32 MIS_TAKEOFF_ALT was echoed
in under 1 ms). MAV_CMD_DO_CHANGE_SPEED, ArduPilot's way, was never sent to this PX4 in any
recording: it is not used (the simulated PX4 answers it UNSUPPORTED).
"""

from __future__ import annotations

from bridge.autopilots.base import GOTO_OFFBOARD_STREAM, TAKEOFF_ARM_IN_OFFBOARD, ParamSetting, Personality, SpeedParam
from protocol import autopilots as ap

MAV_TYPE_GCS = 6
MAV_FRAME_GLOBAL_INT = 5        # AMSL: frame 6 is biased by 2 (origin - home) in this PX4 (measured)
TYPE_MASK_POSITION_ONLY = 0x0DF8

#: the recorded companion's SET_MESSAGE_INTERVALs that PX4 accepted (ACK 0) and obeyed at once: they cut
#: the ~405 msg/s flood by ~140 msg/s (ATTITUDE 99 -> 10 Hz, HIGHRES_IMU 50 -> off) and fix the pose at
#: 10 Hz and HOME_POSITION at 1 Hz. Only intervals measured on the vehicle: turning other streams off was
#: not measured, so it is not done. (CURRENT_MODE would show modes sooner than the 1 Hz HEARTBEAT, but
#: pymavlink 2.4.50's ardupilotmega dialect, the bridge's, cannot decode it.)
PX4_STREAMS_US: tuple[tuple[int, int], ...] = (
    (33, 100_000),      # GLOBAL_POSITION_INT
    (30, 100_000),      # ATTITUDE
    (242, 1_000_000),   # HOME_POSITION
    (105, -1),          # HIGHRES_IMU off
)


def _onboard_udp(instance: int) -> str:
    return f"udpin:127.0.0.1:{ap.px4_onboard_port(instance)}"


PX4_MULTICOPTER = Personality(
    name="PX4 multicopter", family="px4", autopilot=ap.MAV_AUTOPILOT_PX4,
    mav_types=ap.MULTIROTOR_TYPES, platform="uav",
    guided_mode=ap.PX4_OFFBOARD, guided_name="OFFBOARD",
    mode_command=(1.0, float(ap.PX4_MAIN_OFFBOARD), 0.0), set_mode_fallback=False,
    mode_names=ap.px4_mode_name,
    takeoff=TAKEOFF_ARM_IN_OFFBOARD, go_to=GOTO_OFFBOARD_STREAM,
    target_frame=MAV_FRAME_GLOBAL_INT, target_type_mask=TYPE_MASK_POSITION_ONLY, altitude_amsl=True,
    resend_period_s=0.1,             # 10 Hz, as flown in the recording (MAVSDK streams 20 Hz)
    setpoints_before_mode_s=0.5,     # MAVSDK's two setpoints 1 ms before were enough; 5 here
    stream_intervals_us=PX4_STREAMS_US, legacy_streams=False,
    arm_needs_prearm_bit=True,       # SYS_STATUS health PREARM_CHECK, HEARTBEAT system_status 3
    self_disarm_s=11.1,              # COM_DISARM_PRFLT 10 s: "Disarmed by auto preflight disarming"
    heartbeat_type=MAV_TYPE_GCS,     # STATUSTEXT only toward type 6
    speed_after_guided=False,
    params=(ParamSetting("COM_OBL_RC_ACT", 5, ap.MAV_PARAM_TYPE_INT32,
                         "offboard loss -> Hold, not the stock POSCTL that sinks without sticks"),),
    speed_param=SpeedParam("MPC_XY_VEL_MAX", ap.MAV_PARAM_TYPE_REAL32,
                           "OFFBOARD flies position setpoints at MPC_XY_VEL_MAX (stock 12 m/s): capped to v_max"),
    default_master=_onboard_udp,
    notes="OFFBOARD 0x00060000 via DO_SET_MODE(1, 6, 0); setpoints at 10 Hz, frame 5 AMSL; UDP 14540+i",
)
