"""The MAVLink numbers of ArduRover and PX4 that the bridge and the simulated autopilot share.

ArduCopter's tables stay in :mod:`protocol.ardupilot`; this module adds the other two
autopilots the fleet flies, as measured on their SITLs (docs/autopilots.md):

* ArduRover: its own mode numbers (4 is HOLD, not GUIDED; GUIDED is 15), HEARTBEAT type 10;
* PX4: ``custom_mode`` packs a main mode in byte 2 and a sub mode in byte 3 (OFFBOARD is
  main mode 6, ``0x00060000``); DO_SET_MODE takes them as ``(1, main, sub)``; INT32
  parameters travel bytewise in PARAM_SET's float with ``param_type`` 6; SITL instance ``i``
  is system ``i + 1`` and sends its onboard link from UDP ``14580 + i`` to ``14540 + i``.

Plain Python, no pymavlink (tests check the numbers against pymavlink's and the recordings).

>>> hex(px4_custom_mode(PX4_MAIN_OFFBOARD))
'0x60000'
>>> px4_mode_name(0x03040000), px4_mode_name(393216), rover_mode_name(15)
('AUTO.LOITER', 'OFFBOARD', 'GUIDED')
>>> px4_param_int32(5) == struct.unpack("<f", struct.pack("<i", 5))[0]
True
"""

from __future__ import annotations

import struct

__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_PX4", "AUTOPILOT_NAMES",
    "MAV_TYPE_FIXED_WING", "MAV_TYPE_QUADROTOR", "MAV_TYPE_GROUND_ROVER", "MAV_TYPE_SURFACE_BOAT",
    "MAV_TYPE_HEXAROTOR", "MAV_TYPE_OCTOROTOR", "MAV_TYPE_TRICOPTER", "MAV_TYPE_HELICOPTER",
    "MULTIROTOR_TYPES", "GROUND_TYPES",
    "ROVER_MODES", "ROVER_MANUAL", "ROVER_HOLD", "ROVER_RTL", "ROVER_GUIDED", "ROVER_INITIALISING",
    "rover_mode_name",
    "PX4_MAIN_MODES", "PX4_AUTO_SUB_MODES", "PX4_MAIN_POSCTL", "PX4_MAIN_AUTO", "PX4_MAIN_OFFBOARD",
    "PX4_AUTO_TAKEOFF", "PX4_AUTO_LOITER", "PX4_AUTO_MISSION", "PX4_AUTO_LAND",
    "px4_custom_mode", "px4_mode_parts", "px4_mode_name", "PX4_OFFBOARD", "PX4_HOLD",
    "PX4_ONBOARD_LOCAL_BASE_PORT", "PX4_ONBOARD_REMOTE_BASE_PORT", "PX4_GCS_PORT",
    "px4_onboard_port", "px4_sysid",
    "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "px4_param_int32", "px4_param_value",
]

# --------------------------------------------------------------------------- identity
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
AUTOPILOT_NAMES = {MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", MAV_AUTOPILOT_PX4: "PX4"}

MAV_TYPE_FIXED_WING = 1
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_HELICOPTER = 4
MAV_TYPE_GROUND_ROVER = 10
MAV_TYPE_SURFACE_BOAT = 11
MAV_TYPE_HEXAROTOR = 13
MAV_TYPE_OCTOROTOR = 14
MAV_TYPE_TRICOPTER = 15
#: HEARTBEAT types of a vehicle that hovers (ArduCopter's frames; PX4 multicopters)
MULTIROTOR_TYPES = frozenset({MAV_TYPE_QUADROTOR, MAV_TYPE_HELICOPTER, MAV_TYPE_HEXAROTOR, MAV_TYPE_OCTOROTOR,
                              MAV_TYPE_TRICOPTER})
#: HEARTBEAT types of ArduRover's firmware (a rover, or the same firmware on a boat)
GROUND_TYPES = frozenset({MAV_TYPE_GROUND_ROVER, MAV_TYPE_SURFACE_BOAT})

# --------------------------------------------------------------------------- ArduRover
ROVER_MANUAL, ROVER_HOLD, ROVER_RTL, ROVER_GUIDED, ROVER_INITIALISING = 0, 4, 11, 15, 16

#: ArduRover's custom modes (``HEARTBEAT.custom_mode``, ``DO_SET_MODE`` param 2), Rover 4.7.
#: Measured: MANUAL 0 at boot, HOLD 4, RTL 11, GUIDED 15, INITIALISING 16 for ~2.4 s; 2 does not exist.
ROVER_MODES: dict[int, str] = {
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE", 8: "DOCK",
    9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING",
}


def rover_mode_name(custom_mode: int | None) -> str:
    """ArduRover's name of a custom mode (``"?"`` for None, ``"mode<N>"`` if unknown)."""
    if custom_mode is None:
        return "?"
    return ROVER_MODES.get(custom_mode, f"mode{custom_mode}")


# --------------------------------------------------------------------------- PX4 modes
PX4_MAIN_MODES: dict[int, str] = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                                  7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB_MODES: dict[int, str] = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                                      8: "FOLLOW_TARGET", 9: "PRECLAND"}
PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 3, 4, 6
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_LAND = 2, 3, 4, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode``: ``main << 16 | sub << 24`` (px4_custom_mode.h's union, little-endian).

    >>> px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER)
    50593792
    """
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """``(main, sub)`` of a PX4 ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_mode_name(custom_mode: int | None) -> str:
    """``"OFFBOARD"``, ``"AUTO.LOITER"``, ...; ``"?"`` for None, ``"mode0x..."`` if unknown."""
    if custom_mode is None:
        return "?"
    main, sub = px4_mode_parts(custom_mode)
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"mode{custom_mode:#x}"
    if main == PX4_MAIN_AUTO:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


PX4_OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)                # 0x00060000 = 393216
PX4_HOLD = px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER)       # 0x03040000, PX4's boot mode "Hold"

# --------------------------------------------------------------------------- PX4 SITL conventions
#: SITL instance ``-i i``: its onboard ("API") link sends from UDP 14580 + i to 127.0.0.1:14540 + i,
#: and answers only the first peer it heard from (measured). The companion binds 14540 + i.
PX4_ONBOARD_LOCAL_BASE_PORT = 14540
PX4_ONBOARD_REMOTE_BASE_PORT = 14580
PX4_GCS_PORT = 14550


def px4_onboard_port(instance: int) -> int:
    """The UDP port a companion binds for PX4 SITL instance ``instance``: ``14540 + instance``."""
    return PX4_ONBOARD_LOCAL_BASE_PORT + instance


def px4_sysid(instance: int) -> int:
    """The system id of PX4 SITL instance ``instance``: ``instance + 1`` (MAV_SYS_ID, measured)."""
    return instance + 1


# --------------------------------------------------------------------------- parameters
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


def px4_param_int32(value: int) -> float:
    """PARAM_SET's float for a PX4 INT32 parameter: the int's four bytes, not a cast.

    PX4 declares MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (measured: 5.0 cast was
    stored as 1084227584; REAL32 for an INT32 parameter was dropped without a reply).
    """
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def px4_param_value(param_value: float, param_type: int) -> float:
    """A PARAM_VALUE's value as a number: INT32 bytewise back to the int, REAL32 as is.

    >>> px4_param_value(px4_param_int32(-1), MAV_PARAM_TYPE_INT32), px4_param_value(2.5, MAV_PARAM_TYPE_REAL32)
    (-1.0, 2.5)
    """
    if param_type == MAV_PARAM_TYPE_INT32:  # -1 arrives as a NaN (0xFFFFFFFF): read the bits
        return float(struct.unpack("<i", struct.pack("<f", param_value))[0])
    return float(param_value)
