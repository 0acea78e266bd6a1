"""What the bridge node takes in and gives out: telemetry events and actions, plain data.

:mod:`bridge.mavlink_io` turns MAVLink frames into the telemetry events and the MAVLink
actions into frames; :class:`bridge.node.BridgeNode` consumes the events and returns the
actions. The MAVLink numbers are plain ints here (nothing in the node imports pymavlink);
tests check them against pymavlink's.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.messages import Message

# --------------------------------------------------------------------------- MAVLink numbers
# (plain ints: this module never imports pymavlink; tests check them against pymavlink's)
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                    4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000  # PX4 sets it in onboard_control_sensors_health only (measured)

MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
#: position only: ignore velocity (0x38), acceleration (0x1C0), yaw (0x400), yaw rate (0x800)
TYPE_MASK_POSITION_ONLY = 0x0DF8  # 3576, as the recorded session sent it

MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_GLOBAL_POSITION_INT = 33
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

MAV_DATA_STREAM_EXTENDED_STATUS = 2
MAV_DATA_STREAM_POSITION = 6
MAV_DATA_STREAM_EXTRA1 = 10


# --------------------------------------------------------------------------- events in
@dataclass(frozen=True)
class Heartbeat:
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class GlobalPosition:
    sysid: int
    time_boot_ms: int
    lat_e7: int
    lon_e7: int
    alt_mm: int           # AMSL
    relative_alt_mm: int  # above home
    vx_cms: int           # north
    vy_cms: int           # east
    vz_cms: int           # down
    hdg_cdeg: int         # 0..35999, 65535 unknown


@dataclass(frozen=True)
class HomePosition:
    sysid: int
    lat_e7: int
    lon_e7: int
    alt_mm: int


@dataclass(frozen=True)
class Attitude:
    sysid: int
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    compid: int
    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class StatusText:
    sysid: int
    severity: int
    text: str
    text_id: int = 0      # STATUSTEXT.id: non-zero for a text sent in 50-character chunks
    chunk_seq: int = 0


@dataclass(frozen=True)
class ExtendedSysState:
    sysid: int
    landed_state: int  # 0 undefined, 1 on ground, 2 in air, 3 takeoff, 4 landing


@dataclass(frozen=True)
class GpsRaw:
    sysid: int
    fix_type: int
    satellites: int


@dataclass(frozen=True)
class SysStatus:
    sysid: int
    health: int           # onboard_control_sensors_health

    @property
    def prearm_ok(self) -> bool:
        return bool(self.health & MAV_SYS_STATUS_PREARM_CHECK)


@dataclass(frozen=True)
class ParamValue:
    sysid: int
    param_id: str
    param_value: float    # as on the wire (an INT32 of PX4: its bytes)
    param_type: int


Telemetry = (Heartbeat | GlobalPosition | HomePosition | Attitude | CommandAck | StatusText
             | ExtendedSysState | GpsRaw | SysStatus | ParamValue)


# --------------------------------------------------------------------------- actions out
@dataclass(frozen=True)
class SendHeartbeat:
    """Our companion heartbeat (MAV_AUTOPILOT_INVALID; type 18, or 6 toward PX4, which texts only a GCS)."""

    mav_type: int = MAV_TYPE_ONBOARD_CONTROLLER


@dataclass(frozen=True)
class SendCommand:
    """One COMMAND_LONG."""

    target_system: int
    target_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0


@dataclass(frozen=True)
class SendSetMode:
    """The legacy SET_MODE message (never ACKed by ArduCopter)."""

    target_system: int
    custom_mode: int
    base_mode: int = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@dataclass(frozen=True)
class SendPositionTarget:
    """SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_RELATIVE_ALT_INT, position only."""

    target_system: int
    target_component: int
    lat_e7: int
    lon_e7: int
    alt_m: float
    type_mask: int = TYPE_MASK_POSITION_ONLY
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@dataclass(frozen=True)
class SendRequestDataStream:
    """The legacy REQUEST_DATA_STREAM (fallback when SET_MESSAGE_INTERVAL is refused)."""

    target_system: int
    target_component: int
    stream_id: int
    rate_hz: int
    start: bool = True


@dataclass(frozen=True)
class SendParamSet:
    """PARAM_SET; ``value`` already encoded for the wire (PX4 INT32: the int's bytes, param_type 6)."""

    target_system: int
    target_component: int
    param_id: str
    value: float
    param_type: int


@dataclass(frozen=True)
class Fatal:
    """The bridge cannot go on with this vehicle (a personality mismatch): the shell exits non-zero."""

    reason: str


@dataclass(frozen=True)
class Reconnect:
    """Close the MAVLink connection and open it again (the shell reports the outcome)."""


@dataclass(frozen=True)
class Publish:
    """Put ``msg`` on the bus under the relative key ``key``."""

    key: str
    msg: Message


MavAction = SendHeartbeat | SendCommand | SendSetMode | SendPositionTarget | SendRequestDataStream | SendParamSet
Action = MavAction | Reconnect | Publish | Fatal
