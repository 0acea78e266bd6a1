"""What one autopilot's personality declares: the table the bridge node asks instead of testing firmware.

One frozen record per autopilot (after Skybrush's autopilot classes):
the node never compares ``autopilot == ...``; it asks the personality how to change mode,
whether and how to take off, how to go to a point, which streams to ask for, when the
vehicle is ready to arm, what to heartbeat as, and which parameters to set. Pure data and
pure functions; the numbers come from the measurements of each autopilot's SITL
(docs/autopilots.md, and the recordings in tests/data/).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.autopilots import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, px4_param_int32, px4_param_value

#: how the vehicle leaves the ground
TAKEOFF_NAV_RELATIVE = "nav_takeoff_relative"   # ArduCopter: MAV_CMD_NAV_TAKEOFF, p7 metres above home
TAKEOFF_ARM_IN_OFFBOARD = "arm_in_offboard"     # PX4: armed in OFFBOARD with the setpoint up at altitude
TAKEOFF_NONE = "none"                           # ArduRover: NAV_TAKEOFF is UNSUPPORTED; it drives
TAKEOFFS = (TAKEOFF_NAV_RELATIVE, TAKEOFF_ARM_IN_OFFBOARD, TAKEOFF_NONE)

#: how the bridge hands the vehicle a point to go to
GOTO_POSITION_TARGET = "position_target"        # one SET_POSITION_TARGET_GLOBAL_INT is held (ArduPilot GUIDED)
GOTO_OFFBOARD_STREAM = "offboard_stream"        # a setpoint stream, before and while in OFFBOARD (PX4)
GOTOS = (GOTO_POSITION_TARGET, GOTO_OFFBOARD_STREAM)


@dataclass(frozen=True)
class ParamSetting:
    """A parameter the bridge sets once per link-up, with its wire type (6 INT32, 9 REAL32)."""

    name: str
    value: float
    param_type: int
    why: str = ""

    def wire_value(self) -> float:
        """PARAM_SET's float: an INT32 bytewise (PX4's PARAM_ENCODE_BYTEWISE), a REAL32 as is."""
        if self.param_type == MAV_PARAM_TYPE_INT32:
            return px4_param_int32(int(self.value))
        return float(self.value)

    def matches(self, param_value: float, param_type: int) -> bool:
        """A PARAM_VALUE (as on the wire) shows this setting stored (a REAL32 as the float32 it travels as)."""
        want = float(self.value)
        if self.param_type == MAV_PARAM_TYPE_REAL32:
            want = struct.unpack("<f", struct.pack("<f", want))[0]
        return param_type == self.param_type and px4_param_value(param_value, param_type) == want


@dataclass(frozen=True)
class SpeedParam:
    """The parameter that caps the vehicle's horizontal speed in the guided mode, set to the scenario's
    ``v_max_mps`` at every link-up (PX4: MPC_XY_VEL_MAX, the speed an OFFBOARD position setpoint is flown at)."""

    name: str
    param_type: int
    why: str = ""

    def setting(self, v_mps: float) -> ParamSetting:
        return ParamSetting(self.name, float(v_mps), self.param_type, self.why)


@dataclass(frozen=True)
class Driving:
    """A ground vehicle's measured motion, from which the look-ahead is derived (bridge.lookahead)."""

    cruise_mps: float          # WP_SPEED as measured (rover-skid: 3 m/s)
    brake_mps2: float          # deceleration toward a target (measured ~0.58 m/s^2)
    reaction_s: float          # pose age + message latency + control loop, covered by the look-ahead
    pivot_angle_rad: float     # a turn sharper than this is a stop and a pivot (WP_PIVOT_ANGLE 60 deg)
    reach_radius_m: float      # WP_RADIUS: the vehicle counts a target reached within this


@dataclass(frozen=True)
class Personality:
    """One autopilot's rules, declared once (see the module docstring and docs/autopilots.md)."""

    name: str                                   # "ArduCopter", "ArduRover", "PX4 multicopter"
    family: str                                 # the --autopilot value it answers to: ardupilot | px4
    autopilot: int                              # HEARTBEAT.autopilot
    mav_types: frozenset[int]                   # HEARTBEAT.type values it covers
    platform: str                               # "uav" or "ugv": what it can carry in a game
    guided_mode: int                            # HEARTBEAT.custom_mode of the mode the bridge drives in
    guided_name: str
    mode_command: tuple[float, float, float]    # MAV_CMD_DO_SET_MODE params 1-3 for guided_mode
    set_mode_fallback: bool                     # SET_MODE if DO_SET_MODE is UNSUPPORTED
    mode_names: Callable[[int | None], str]
    takeoff: str                                # one of TAKEOFFS
    go_to: str                                  # one of GOTOS
    target_frame: int                           # SET_POSITION_TARGET_GLOBAL_INT coordinate_frame
    target_type_mask: int
    altitude_amsl: bool                         # target and takeoff altitudes are AMSL (PX4), not above home
    resend_period_s: float | None               # None: the bridge's setting; 0: each target once; PX4 0.1
    setpoints_before_mode_s: float              # OFFBOARD: stream this long before DO_SET_MODE
    stream_intervals_us: tuple[tuple[int, int], ...]
    legacy_streams: bool                        # REQUEST_DATA_STREAM works as a fallback
    arm_needs_prearm_bit: bool                  # wait for SYS_STATUS health PREARM_CHECK / status 3 to arm
    self_disarm_s: float | None                 # armed on the ground, it disarms itself after this
    heartbeat_type: int                         # the bridge's own HEARTBEAT.type toward this autopilot
    speed_after_guided: bool                    # DO_CHANGE_SPEED after every entry into guided_mode
    params: tuple[ParamSetting, ...] = ()
    speed_param: SpeedParam | None = None       # caps the speed to v_max by a parameter (PX4), not a command
    driving: Driving | None = None
    default_master: Callable[[int], str] = field(default=lambda i: f"tcp:127.0.0.1:{5760 + 10 * i}")
    notes: str = ""

    def is_guided(self, custom_mode: int | None) -> bool:
        """The vehicle is in the mode the bridge drives it in."""
        return custom_mode == self.guided_mode

    def mode_name(self, custom_mode: int | None) -> str:
        return self.mode_names(custom_mode)

    def platform_mismatch(self, platform: str) -> str | None:
        """Why this vehicle cannot be the scenario's ``platform`` sensor (None: it can)."""
        if platform == self.platform:
            return None
        want = "a UGV (ArduRover)" if platform == "ugv" else "a UAV (ArduCopter or PX4 multicopter)"
        return f"the vehicle is {self.name}, but the scenario's sensor is {want}"
