"""A simulated ArduCopter on the MAVLink wire: ``python -m sim.autopilot --id i``.

It serves like ArduPilot SITL's SERIAL0 -- TCP port 5760 + 10 * i by default (``--listen``
to change it, ``--out udp:HOST:PORT`` to also send to a UDP peer as SITL/MAVProxy
``--out`` do) -- except that it accepts any number of TCP clients at once, each its own
channel with its own stream rates (SITL serves one client per port). A bridge, MAVSDK,
``mavutil`` or MAVProxy can all connect.

The vehicle is :class:`sim.copter.PointMassCopter` with the scenario UAV's maximum speed,
acceleration and climb rate (exposed as WPNAV_SPEED / WPNAV_ACCEL / WPNAV_SPEED_UP),
started at its AOI position (home there), in real time times ``--speedup`` like SITL's
(every timer -- boot, heartbeats, streams, failsafes -- runs on the simulated clock).

What it speaks (see :class:`SimAutopilot`): HEARTBEAT (quadrotor, ArduPilot, armed flag
in base_mode, ArduCopter custom modes STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9),
SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, VFR_HUD,
EKF_STATUS_REPORT, BATTERY_STATUS, SYSTEM_TIME, HOME_POSITION, EXTENDED_SYS_STATE,
AUTOPILOT_VERSION, STATUSTEXT, TIMESYNC, GPS_GLOBAL_ORIGIN, PARAM_VALUE; COMMAND_LONG and COMMAND_INT (ARM_DISARM,
NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_SET_MODE, DO_REPOSITION, DO_CHANGE_SPEED,
SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
DO_SEND_BANNER) each with exactly one COMMAND_ACK, SET_MODE, SET_POSITION_TARGET_LOCAL_NED
and _GLOBAL_INT, REQUEST_DATA_STREAM, PARAM_REQUEST_LIST / READ / SET, TIMESYNC and the
mission protocol for an (empty) mission. Optional MAVLink 2 signing (``--signing-key``):
everything sent is signed, everything unsigned is dropped.

Behaviour follows the measurements of a real ArduCopter SITL (``ARDUCOPTER.md`` beside
the design document) wherever they and the issue text differ. Each place:

* **GCS failsafe.** The issue: "no companion heartbeat for FS_GCS_TIMEOUT -> LOITER, or
  RTL if configured". Measured: heartbeats from the companion (1/191) never count; only
  heartbeats from sysid MAV_GCS_SYSID (255) do; FS_GCS_ENABLE defaults to 0, so losing
  every heartbeat does nothing (12 s measured: no text, mode and position held); with
  FS_GCS_ENABLE = 1, FS_GCS_TIMEOUT (5 s) after the last GCS heartbeat come "GCS
  Failsafe", mode RTL and system_status 5 -- never LOITER -- and when GCS heartbeats
  resume, "GCS Failsafe Cleared" with the mode *staying* RTL. Implemented exactly so
  (FS_GCS_ENABLE 5 lands instead, as ArduCopter's option does; onboard-computer
  components 191-194 never count even on sysid 255).
* **SET_MODE is never acknowledged** (measured); DO_SET_MODE gets one ACK. A mode change
  sends one extra HEARTBEAT at once (measured). An unknown mode gets "No such mode N"
  (severity 4) and, for DO_SET_MODE, result FAILED (measured). While disarmed every mode
  is accepted, even before a position estimate (measured).
* **Arming** is refused (FAILED, with severity-2 "Arm: ..." texts) until the EKF has a
  position: "Arm: EKF attitude is bad" right after boot, "Arm: AHRS: waiting for home"
  until home is set, "Arm: Need Position Estimate" until the EKF uses GPS (measured order
  and texts), and outside GUIDED/STABILIZE ("Arm: Mode not armable", as the issue asks).
  NAV_TAKEOFF while disarmed: FAILED with no text (measured).
* **Boot timeline** (measured on SITL, boot clock): GPS fix 10 s (GLOBAL_POSITION_INT
  streams lat = lon = 0 before it), EKF origin and home 20 s (HOME_POSITION starts then;
  REQUEST_MESSAGE for it before that is ACCEPTED and sends nothing), EKF using GPS 41.8 s
  (arming possible; LOCAL_POSITION_NED starts only then). ``--sitl-timing`` reproduces
  these; by default they are scaled down to ``--ekf-ready-s`` (2 s) so games start fast.
* **Nothing streams until requested** (measured): only HEARTBEAT (1 Hz), the boot
  STATUSTEXTs, parameter-save PARAM_VALUEs (STAT_RUNTIME every 30 s, index 65535),
  TIMESYNC every 10 s and GPS_GLOBAL_ORIGIN (at origin set and at arming) come unasked.
  A MAVSDK client must therefore call ``telemetry.set_rate_position()`` (and the others
  it needs): MAVSDK 4.1 does not ask by itself, exactly as against a real SITL.
* **HEARTBEAT** (measured): type 2, autopilot 3, mavlink_version 3; base_mode 81/89
  disarmed, 217 armed -- bit 0x08 follows the position controller (set in GUIDED, LOITER,
  LAND, RTL in flight, and at boot), not the mode; system_status 1 in the first heartbeat,
  3 on the ground armed or not, 4 airborne, 5 in GCS failsafe. No extra heartbeat on
  arming (the armed bit shows at the next regular one).
* **Position targets are held without re-sending** (measured): a GUIDED position target
  never times out; GUID_TIMEOUT (3 s) applies to velocity targets only. Targets are
  ignored outside GUIDED, never ACKed or echoed (measured).
* **Takeoff and landing** (measured): ~4 s of spool-up before the climb (0.5 m at 4.5 s,
  9 m at ~9 s for 10 m; ``--spool-s``, 3.9 s with ``--sitl-timing``, 1 s by default); LAND descends at LAND_SPEED 0.5 m/s below LAND_ALT_LOW (10 m),
  faster above; the mode stays LAND after touchdown and the motors disarm ~3 s after it.
* **Parameters** (measured values and types): FS_GCS_ENABLE 0, FS_GCS_TIMEOUT 5,
  WPNAV_SPEED 1000, WPNAV_ACCEL 250, PILOT_SPEED_UP 250, GUID_TIMEOUT 3, FENCE_ENABLE 0
  (1 when a scenario gives the AOI geofence), DISARM_DELAY 10, LAND_SPEED 50, MAV_SYSID 1,
  MAV_GCS_SYSID 255, MAV_OPTIONS 0 ...; replies to PARAM_REQUEST_READ by name carry
  param_index 65535; an unknown name gets no reply (measured).
* **AUTOPILOT_VERSION**: flight_sw_version 0x04070000 (4.7.0 DEV) like the measured one;
  capabilities are the measured 0xFBEF without FTP (bit 0x20: not simulated, and a client
  that sees it would try MAVLink FTP).
* **Geofence** (issue; not measured): leaving the AOI square is prevented by stopping at
  the fence (FENCE_MARGIN 2 m inside): every target is clamped into it.

Not simulated: RC input (STABILIZE in the air simply holds position), battery drain,
wind, sensor noise, AUTO missions (uploads are stored and acknowledged, never flown), the
~100 ms SITL takes to answer a parameter read (answered at once here), MAVLink FTP, and
ArduPilot's jerk-limited S-curves (the point mass brakes on a sqrt(2 a d) profile: with
the default limits it is within 1 m of the recorded 36 m target after 7.0 s -- measured
7.6 s -- peaking at 9.5 m/s against 7.3 and overshooting 0.2 m against 0.7).
"""

from __future__ import annotations

import argparse
import logging
import math
import select
import signal
import socket
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.geo import GeoFrame
from protocol.cli import add_common_args, run_main, setup_logging
from sim.copter import CopterLimits, PointMassCopter

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- constants
STABILIZE, GUIDED, LOITER, RTL, LAND = 0, 4, 5, 6, 9
SIM_MODES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL", LAND: "LAND"}
ARDUCOPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                    17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
                    22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL",
                    28: "TURTLE"}
ARMABLE_MODES = (GUIDED, STABILIZE)
POS_CONTROL_MODES = (GUIDED, LOITER, LAND)

BASE_DISARMED = 81   # CUSTOM_MODE_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED (measured)
FLAG_GUIDED = 8      # follows the position controller (measured)
FLAG_ARMED = 128

MAV_STATE_BOOT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 1, 3, 4, 5
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4

SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_INFO = 2, 4, 6

FLIGHT_SW_VERSION = 0x04070000
CAPABILITIES = 0xFBEF & ~0x20
FLIGHT_CUSTOM_VERSION = list(b"mttsim01")
BANNER = ("ArduCopter V4.7.0-dev (mttsim01)", "sim.autopilot point-mass copter", "Frame: QUAD/PLUS")

GRAVITY_MPS2 = 9.80665
YAW_SLEW_RADPS = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s
LAND_DETECT_S = 3.0                  # touchdown -> disarm (measured 2.9 s)
FORCE_ARM_MAGIC = (2989.0, 21196.0)

# MAV_PARAM_TYPE
P_INT8, P_INT16, P_INT32, P_REAL32 = 2, 4, 6, 9

# messages that SET_MESSAGE_INTERVAL / REQUEST_MESSAGE can ask for
MSG = mavlink
STREAMABLE = {
    MSG.MAVLINK_MSG_ID_SYS_STATUS, MSG.MAVLINK_MSG_ID_SYSTEM_TIME, MSG.MAVLINK_MSG_ID_GPS_RAW_INT,
    MSG.MAVLINK_MSG_ID_ATTITUDE, MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    MSG.MAVLINK_MSG_ID_VFR_HUD, MSG.MAVLINK_MSG_ID_EKF_STATUS_REPORT, MSG.MAVLINK_MSG_ID_HOME_POSITION,
    MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, MSG.MAVLINK_MSG_ID_BATTERY_STATUS,
}
REQUESTABLE = STREAMABLE | {MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION, MSG.MAVLINK_MSG_ID_HEARTBEAT}
#: REQUEST_DATA_STREAM groups (ArduPilot's stream sets, restricted to what is simulated)
DATA_STREAMS = {
    MSG.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG.MAVLINK_MSG_ID_SYS_STATUS, MSG.MAVLINK_MSG_ID_GPS_RAW_INT),
    MSG.MAV_DATA_STREAM_POSITION: (MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    MSG.MAV_DATA_STREAM_EXTRA1: (MSG.MAVLINK_MSG_ID_ATTITUDE,),
    MSG.MAV_DATA_STREAM_EXTRA2: (MSG.MAVLINK_MSG_ID_VFR_HUD,),
    MSG.MAV_DATA_STREAM_EXTRA3: (MSG.MAVLINK_MSG_ID_SYSTEM_TIME, MSG.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                                 MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, MSG.MAVLINK_MSG_ID_BATTERY_STATUS),
}


class AutopilotError(ValueError):
    """A bad autopilot configuration (shown as one line by the shell)."""


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class BootTiming:
    """Boot-clock instants of the estimator's milestones, and the takeoff spool-up.

    ``gps_s``: first GPS fix (lat/lon stop reading 0); ``home_s``: EKF origin and home set;
    ``ekf_s``: EKF using GPS -- arming allowed, LOCAL_POSITION_NED available;
    ``spool_s``: motor spool-up between an accepted NAV_TAKEOFF and the climb.
    """

    gps_s: float = 10.0
    home_s: float = 20.0
    ekf_s: float = 41.8
    spool_s: float = 3.9

    def __post_init__(self) -> None:
        if not 0.0 <= self.gps_s <= self.home_s <= self.ekf_s:
            raise AutopilotError(f"boot timing: expected 0 <= gps_s <= home_s <= ekf_s, got "
                                 f"{self.gps_s}, {self.home_s}, {self.ekf_s}")
        if self.spool_s < 0:
            raise AutopilotError(f"boot timing: spool_s must be >= 0, got {self.spool_s}")

    @classmethod
    def sitl(cls) -> BootTiming:
        """The measured ArduCopter SITL values (ARDUCOPTER.md)."""
        return cls()

    @classmethod
    def scaled(cls, ekf_s: float = 2.0, spool_s: float = 1.0) -> BootTiming:
        """The SITL profile shrunk so that the EKF is ready at ``ekf_s``."""
        k = ekf_s / 41.8
        return cls(gps_s=10.0 * k, home_s=20.0 * k, ekf_s=ekf_s, spool_s=spool_s)


@dataclass(frozen=True)
class AutopilotConfig:
    """One simulated vehicle.

    ``fence``: (x_min, y_min, x_max, y_max) of the AOI geofence in the AOI frame, or None.
    ``params``: overrides of the default parameters, (name, value) pairs.
    ``message_interval``: False emulates firmware without SET_MESSAGE_INTERVAL (UNSUPPORTED).
    """

    frame: GeoFrame
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    limits: CopterLimits = field(default_factory=CopterLimits)
    fence: tuple[float, float, float, float] | None = None
    timing: BootTiming = field(default_factory=BootTiming.scaled)
    sysid: int = 1
    compid: int = 1
    params: tuple[tuple[str, float], ...] = ()
    message_interval: bool = True
    physics_dt_s: float = 0.02
    speedup: float = 1.0


def default_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
    """Name -> (value, MAV_PARAM_TYPE), the measured defaults where measured."""
    lim = cfg.limits
    p: dict[str, tuple[float, int]] = {
        "DISARM_DELAY": (10.0, P_INT8),
        "FENCE_ENABLE": (1.0 if cfg.fence is not None else 0.0, P_INT8),
        "FENCE_MARGIN": (2.0, P_REAL32),
        "FS_GCS_ENABLE": (0.0, P_INT8),
        "FS_GCS_TIMEOUT": (5.0, P_REAL32),
        "FS_OPTIONS": (16.0, P_INT32),
        "GUID_OPTIONS": (0.0, P_INT32),
        "GUID_TIMEOUT": (3.0, P_REAL32),
        "LAND_ALT_LOW": (1000.0, P_INT16),
        "LAND_SPEED": (50.0, P_INT16),
        "LAND_SPEED_HIGH": (0.0, P_INT16),
        "MAV_GCS_SYSID": (255.0, P_INT16),
        "MAV_OPTIONS": (0.0, P_INT16),
        "MAV_SYSID": (float(cfg.sysid), P_INT16),
        "PILOT_SPEED_UP": (250.0, P_INT16),
        "RTL_ALT": (1500.0, P_INT32),
        "SIM_SPEEDUP": (float(cfg.speedup), P_REAL32),
        "STAT_RUNTIME": (0.0, P_INT32),
        "WPNAV_ACCEL": (round(lim.accel_max_mps2 * 100.0, 3), P_REAL32),
        "WPNAV_SPEED": (round(lim.v_max_mps * 100.0, 3), P_REAL32),
        "WPNAV_SPEED_DN": (150.0, P_REAL32),
        "WPNAV_SPEED_UP": (round(lim.climb_rate_mps * 100.0, 3), P_REAL32),
    }
    for name, value in cfg.params:
        if name not in p:
            raise AutopilotError(f"--param {name}: unknown parameter (known: {', '.join(sorted(p))})")
        p[name] = (float(value), p[name][1])
    return p


Out = tuple[int | None, Any]  # (link id, or None for every link; a pymavlink message)


@dataclass
class _LinkState:
    intervals: dict[int, float] = field(default_factory=dict)  # msg id -> sim seconds
    next_t: dict[int, float] = field(default_factory=dict)
    upload: dict[str, Any] | None = None                        # mission upload in progress


def _text(severity: int, text: str) -> Any:
    return mavlink.MAVLink_statustext_message(severity=severity, text=text.encode()[:50], id=0, chunk_seq=0)


def _cast(value: float, ptype: int) -> float:
    return float(value) if ptype == P_REAL32 else float(int(round(value)))


# --------------------------------------------------------------------------- the vehicle
class SimAutopilot:
    """The simulated ArduCopter: MAVLink messages in, MAVLink messages out (no sockets).

    Time ``t`` is the boot clock in simulated seconds. :meth:`handle` takes one decoded
    message from link ``link``; :meth:`advance` runs physics and timers up to ``t``. Both
    return ``(link, message)`` pairs (link None: every link).
    """

    def __init__(self, cfg: AutopilotConfig) -> None:
        self.cfg = cfg
        self.frame = cfg.frame
        self.params = default_params(cfg)
        self.links: dict[int, _LinkState] = {}
        self.t = 0.0
        self.t_phys = 0.0
        self.copter = PointMassCopter(limits=cfg.limits, pos=np.array([cfg.start_x_m, cfg.start_y_m, 0.0]))
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.accel = np.zeros(3)
        self.mode = STABILIZE
        self.armed = False
        self.landed = True
        self.landed_since = 0.0
        self.touchdown_t: float | None = None
        self.spool_until: float | None = None
        self.takeoff_alt: float | None = None      # GUIDED takeoff altitude (held after the climb)
        self.taking_off = False
        self.target: np.ndarray | None = None      # GUIDED position target (AOI, z up)
        self.vel_cmd: np.ndarray | None = None     # GUIDED velocity target (AOI, z up)
        self.vel_cmd_t = -math.inf
        self.hold: np.ndarray | None = None        # LOITER / hold point
        self.rtl_stage = ""
        self.land_xy: np.ndarray | None = None
        self.speed_override: float | None = None   # DO_CHANGE_SPEED
        self.home: np.ndarray | None = None
        self.pos_active_t = 0.0                     # last time the position controller ran
        self.gcs_last_t: float | None = None
        self.failsafe_gcs = False
        self.boot_events = self._boot_events()
        self.next_hb = 0.0
        self.first_hb = True
        self.next_timesync = 10.0
        self.next_stat = 30.0
        self.mission: list[Any] = []
        self.fence_warned_t = -math.inf
        self.counters: dict[str, int] = {"commands": 0, "acks": 0, "targets": 0, "heartbeats_in": 0}

    # ------------------------------------------------------------------ parameters
    def param(self, name: str) -> float:
        return self.params[name][0]

    # ------------------------------------------------------------------ links
    def add_link(self, link: int) -> None:
        self.links[link] = _LinkState()

    def remove_link(self, link: int) -> None:
        self.links.pop(link, None)

    # ------------------------------------------------------------------ state views
    @property
    def pos(self) -> np.ndarray:
        """AOI position (x east, y north, z = altitude above home), metres."""
        return self.copter.pos

    @property
    def gps_ok(self) -> bool:
        return self.t >= self.cfg.timing.gps_s

    @property
    def home_set(self) -> bool:
        return self.home is not None

    @property
    def ekf_ok(self) -> bool:
        return self.t >= self.cfg.timing.ekf_s

    def base_mode(self) -> int:
        b = BASE_DISARMED
        # ArduCopter sets 0x08 while pos_control->is_active_xy(): run within the last tick
        # (and during boot: 89 in the first heartbeat, measured)
        if self.first_hb or self.t - self.pos_active_t <= 1.5 * self.cfg.physics_dt_s or self._pos_controller_runs():
            b |= FLAG_GUIDED
        if self.armed:
            b |= FLAG_ARMED
        return b

    def _pos_controller_runs(self) -> bool:
        return self.mode in POS_CONTROL_MODES or (self.mode == RTL and self.armed)

    def system_status(self) -> int:
        if self.first_hb:
            return MAV_STATE_BOOT
        if self.failsafe_gcs:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if (self.armed and not self.landed) else MAV_STATE_STANDBY

    def landed_state(self) -> int:
        if self.landed and self.spool_until is None:
            return LANDED_ON_GROUND
        if self.spool_until is not None or self.taking_off:
            return LANDED_TAKEOFF
        if self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land"):
            return LANDED_LANDING
        return LANDED_IN_AIR

    # ------------------------------------------------------------------ messages
    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(type=mavlink.MAV_TYPE_QUADROTOR, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 base_mode=self.base_mode(), custom_mode=self.mode,
                                                 system_status=self.system_status(), mavlink_version=3)

    def _boot_ms(self) -> int:
        # the time of the state the message carries (the last physics step)
        return int(round(self.t_phys * 1000.0)) & 0xFFFFFFFF

    def _latlon(self, x: float, y: float) -> tuple[int, int]:
        lat, lon = self.frame.aoi_to_latlon_e7(x, y)
        return int(lat), int(lon)

    def _ned_vel(self) -> tuple[float, float, float]:
        v = self.copter.vel
        return float(v[1]), float(v[0]), float(-v[2])

    def msg_global_position(self) -> Any:
        if not self.gps_ok:
            return mavlink.MAVLink_global_position_int_message(self._boot_ms(), 0, 0, 0, 0, 0, 0, 0,
                                                               int(math.degrees(self.yaw) % 360 * 100))
        x, y, z = self.pos
        lat, lon = self._latlon(x, y)
        vn, ve, vd = self._ned_vel()
        rel = int(round(z * 1000)) if self.home_set else 0
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms=self._boot_ms(), lat=lat, lon=lon, alt=int(round((self.frame.alt_m + z) * 1000)),
            relative_alt=rel, vx=int(round(vn * 100)), vy=int(round(ve * 100)), vz=int(round(vd * 100)),
            hdg=int(math.degrees(self.yaw) % 360 * 100) % 36000)

    def msg_local_position(self) -> Any | None:
        if not self.ekf_ok or self.home is None:
            return None
        x, y, z = self.pos
        vn, ve, vd = self._ned_vel()
        return mavlink.MAVLink_local_position_ned_message(self._boot_ms(), float(y - self.home[1]),
                                                          float(x - self.home[0]), float(-z), vn, ve, vd)

    def msg_attitude(self) -> Any:
        a = self.accel
        an, ae = a[1], a[0]
        fwd = an * math.cos(self.yaw) + ae * math.sin(self.yaw)
        right = -an * math.sin(self.yaw) + ae * math.cos(self.yaw)
        pitch = -math.atan2(fwd, GRAVITY_MPS2)
        roll = math.atan2(right, GRAVITY_MPS2)
        yaw = math.atan2(math.sin(self.yaw), math.cos(self.yaw))
        return mavlink.MAVLink_attitude_message(self._boot_ms(), roll, pitch, yaw, 0.0, 0.0, self.yaw_rate)

    def msg_gps_raw(self) -> Any:
        if not self.gps_ok:
            return mavlink.MAVLink_gps_raw_int_message(int(self.t * 1e6), 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        x, y, z = self.pos
        lat, lon = self._latlon(x, y)
        v = self.copter.vel
        cog = int(math.degrees(math.atan2(v[0], v[1])) % 360 * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            time_usec=int(self.t * 1e6), fix_type=3, lat=lat, lon=lon, alt=int(round((self.frame.alt_m + z) * 1000)),
            eph=121, epv=200, vel=int(round(math.hypot(v[0], v[1]) * 100)), cog=cog, satellites_visible=10)

    def msg_home(self) -> Any | None:
        if self.home is None:
            return None
        lat, lon = self._latlon(self.home[0], self.home[1])
        nan = float("nan")
        return mavlink.MAVLink_home_position_message(
            latitude=lat, longitude=lon, altitude=int(round(self.frame.alt_m * 1000)), x=0.0, y=0.0, z=0.0,
            q=[nan, nan, nan, nan], approach_x=0.0, approach_y=0.0, approach_z=0.0, time_usec=int(self.t * 1e6))

    def msg_origin(self) -> Any | None:
        if self.home is None:
            return None
        lat, lon = self._latlon(self.home[0], self.home[1])
        return mavlink.MAVLink_gps_global_origin_message(lat, lon, int(round(self.frame.alt_m * 1000)),
                                                         int(self.t * 1e6))

    def msg_sys_status(self) -> Any:
        health = 1467087919 if self.ekf_ok else 1198652463
        current = 2800 if self.armed and not self.landed else 0
        return mavlink.MAVLink_sys_status_message(1399979055, 1398930479, health, 0, 12600, current, 100,
                                                  0, 0, 0, 0, 0, 0, 0, 0, 0)

    def msg_battery(self) -> Any:
        current = 2800 if self.armed and not self.landed else 0
        return mavlink.MAVLink_battery_status_message(
            id=0, battery_function=0, type=0, temperature=32767, voltages=[12600] + [65535] * 9,
            current_battery=current, current_consumed=0, energy_consumed=0, battery_remaining=100, time_remaining=0,
            charge_state=1, voltages_ext=[0, 0, 0, 0], mode=0, fault_bitmask=0)

    def msg_extended_sys_state(self) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(vtol_state=0, landed_state=self.landed_state())

    def msg_ekf(self) -> Any:
        flags = 831 if self.ekf_ok else (165 if self.gps_ok else 161)
        return mavlink.MAVLink_ekf_status_report_message(flags, 0.01, 0.01, 0.01, 0.01, 0.0, 0.0)

    def msg_vfr_hud(self) -> Any:
        v = self.copter.vel
        gs = float(math.hypot(v[0], v[1]))
        throttle = 0 if self.landed else 39
        return mavlink.MAVLink_vfr_hud_message(gs, gs, int(math.degrees(self.yaw) % 360), throttle,
                                               float(self.frame.alt_m + self.pos[2]), float(v[2]))

    def msg_system_time(self) -> Any:
        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms())

    def msg_autopilot_version(self) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            capabilities=CAPABILITIES, flight_sw_version=FLIGHT_SW_VERSION, middleware_sw_version=0, os_sw_version=0,
            board_version=0, flight_custom_version=FLIGHT_CUSTOM_VERSION, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=0, uid2=[0] * 18)

    def message(self, msg_id: int) -> Any | None:
        """The current instance of message ``msg_id``; None if it cannot be sent now."""
        M = mavlink
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return self.msg_global_position()
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return self.msg_attitude()
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self.msg_sys_status()
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return self.msg_local_position()
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self.msg_home()
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self.msg_gps_raw()
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self.msg_extended_sys_state()
        if msg_id == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            return self.msg_ekf()
        if msg_id == M.MAVLINK_MSG_ID_VFR_HUD:
            return self.msg_vfr_hud()
        if msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self.msg_battery()
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return self.msg_system_time()
        if msg_id == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return self.msg_origin()
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.msg_autopilot_version()
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        return None

    def param_value(self, name: str, index: int = 65535) -> Any:
        value, ptype = self.params[name]
        return mavlink.MAVLink_param_value_message(param_id=name.encode(), param_value=value, param_type=ptype,
                                                   param_count=len(self.params), param_index=index)

    # ------------------------------------------------------------------ boot events
    def _boot_events(self) -> list[tuple[float, str]]:
        tm = self.cfg.timing
        ev = [(0.0, "ready"), (0.05 * tm.ekf_s, "ekf_init"), (tm.gps_s, "gps"), (tm.home_s, "home"),
              (tm.ekf_s, "ekf")]
        return sorted(ev, key=lambda e: e[0])

    def _boot_event(self, name: str) -> list[Out]:
        out: list[Out] = []
        if name == "ready":
            out += [(None, _text(SEVERITY_INFO, "ArduPilot Ready")), (None, _text(SEVERITY_INFO, "AHRS: DCM active"))]
        elif name == "ekf_init":
            out += [(None, _text(SEVERITY_INFO, "EKF3 IMU0 initialised")), (None, _text(SEVERITY_INFO, "AHRS: EKF3 active"))]
        elif name == "gps":
            out.append((None, _text(SEVERITY_INFO, "GPS 1: detected u-blox")))
        elif name == "home":
            self.home = np.array([self.pos[0], self.pos[1], 0.0])
            out.append((None, self.msg_origin()))
            out.append((None, _text(SEVERITY_INFO, "EKF3 IMU0 origin set")))
            out.append((None, _text(SEVERITY_INFO, f"Field Elevation Set: {round(self.frame.alt_m):.0f}m")))
        elif name == "ekf":
            out.append((None, _text(SEVERITY_INFO, "EKF3 IMU0 is using GPS")))
        return out

    # ------------------------------------------------------------------ time
    def next_due(self) -> float:
        """Boot-clock time of the next output due (streams, heartbeat, timers)."""
        t = [self.next_hb, self.t + 0.1]
        if self.boot_events:
            t.append(self.boot_events[0][0])
        for ls in self.links.values():
            t.extend(ls.next_t.values())
        return min(t)

    def advance(self, t: float) -> list[Out]:
        """Run physics and every timer up to boot time ``t``."""
        out: list[Out] = []
        t = max(t, self.t)
        out += self._physics(t)
        self.t = t
        while self.boot_events and self.boot_events[0][0] <= t:
            out += self._boot_event(self.boot_events.pop(0)[1])
        if t >= self.next_hb:
            out.append((None, self.heartbeat()))
            self.first_hb = False
            self.next_hb += 1.0
            if self.next_hb <= t:  # fell behind (e.g. the first call): keep a 1 s cadence from now
                self.next_hb = t + 1.0
        if t >= self.next_timesync:
            out.append((None, mavlink.MAVLink_timesync_message(0, int(t * 1e9))))
            self.next_timesync += 10.0
        if t >= self.next_stat:
            self.params["STAT_RUNTIME"] = (float(int(t)), P_INT32)
            out.append((None, self.param_value("STAT_RUNTIME")))
            self.next_stat += 30.0
        out += self._failsafe(t)
        for link, ls in self.links.items():
            for msg_id, due in list(ls.next_t.items()):
                if due > t:
                    continue
                interval = ls.intervals[msg_id]
                ls.next_t[msg_id] = due + interval if t - due < interval else t + interval
                m = self.message(msg_id)
                if m is not None:
                    out.append((link, m))
        return out

    # ------------------------------------------------------------------ physics
    def _limits(self, target: np.ndarray | None) -> CopterLimits:
        v = self.param("WPNAV_SPEED") / 100.0
        if self.speed_override is not None:
            v = min(v, self.speed_override)
        up = self.param("WPNAV_SPEED_UP") / 100.0
        down = self.param("WPNAV_SPEED_DN") / 100.0
        climb = up
        if target is not None and target[2] < self.pos[2]:
            climb = down
            if self._landing():
                low = self.param("LAND_ALT_LOW") / 100.0
                high = self.param("LAND_SPEED_HIGH") / 100.0 or down
                climb = self.param("LAND_SPEED") / 100.0 if self.pos[2] <= low else high
        return CopterLimits(v_max_mps=max(v, 0.01), climb_rate_mps=max(climb, 0.01),
                            accel_max_mps2=max(self.param("WPNAV_ACCEL") / 100.0, 0.01))

    def _landing(self) -> bool:
        return self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land")

    def _stopping_point(self) -> np.ndarray:
        v = self.copter.vel
        a = max(self.param("WPNAV_ACCEL") / 100.0, 0.01)
        p = self.pos + v * (np.linalg.norm(v[:2]) / (2.0 * a))
        p[2] = self.pos[2] + v[2] * abs(v[2]) / (2.0 * a)
        return self._fenced(p)

    def _fenced(self, p: np.ndarray) -> np.ndarray:
        f = self.cfg.fence
        if f is None or self.param("FENCE_ENABLE") < 0.5:
            return p
        m = min(self.param("FENCE_MARGIN"), 0.25 * (f[2] - f[0]), 0.25 * (f[3] - f[1]))
        q = p.copy()
        q[0] = min(max(q[0], f[0] + m), f[2] - m)
        q[1] = min(max(q[1], f[1] + m), f[3] - m)
        return q

    def _nav_target(self) -> np.ndarray | None:
        """Where the position controller is heading now (None: nothing to control)."""
        if not self.armed or (self.landed and self.spool_until is None):
            return None
        if self.spool_until is not None:
            return None  # spooling up on the ground
        p = self.pos
        if self.mode == GUIDED:
            if self.vel_cmd is not None:
                if self.t - self.vel_cmd_t <= self.param("GUID_TIMEOUT"):
                    # carrot ahead by max(0.5 s, |v| / 2a): the braking profile then flies at ~|v|
                    a = max(self.param("WPNAV_ACCEL") / 100.0, 0.01)
                    look = max(0.5, float(np.linalg.norm(self.vel_cmd)) / (2.0 * a))
                    return self._fenced(p + self.vel_cmd * look)
                self.vel_cmd = None
                self.hold = self._stopping_point()
            if self.target is not None:
                return self.target
            if self.takeoff_alt is not None:
                if self.hold is None:
                    self.hold = np.array([p[0], p[1], self.takeoff_alt])
                return self.hold
        if self.mode == RTL:
            return self._rtl_target()
        if self.mode == LAND:
            if self.land_xy is None:
                self.land_xy = self._stopping_point()[:2]
            return np.array([self.land_xy[0], self.land_xy[1], -1.0])  # below ground: land at LAND_SPEED
        if self.hold is None:
            self.hold = self._stopping_point()
        return self.hold

    def _rtl_target(self) -> np.ndarray:
        home = self.home if self.home is not None else np.array([self.pos[0], self.pos[1], 0.0])
        rtl_alt = max(self.param("RTL_ALT") / 100.0, 0.0)
        p = self.pos
        if self.rtl_stage == "":
            self.rtl_stage = "climb"
            self.rtl_alt = max(rtl_alt, float(p[2]))
            self.rtl_xy = p[:2].copy()
        if self.rtl_stage == "climb":
            if p[2] >= self.rtl_alt - 0.2:
                self.rtl_stage = "return"
            else:
                return np.array([self.rtl_xy[0], self.rtl_xy[1], self.rtl_alt])
        if self.rtl_stage == "return":
            if math.hypot(home[0] - p[0], home[1] - p[1]) < 0.5 and self.copter.speed_xy < 0.3:
                self.rtl_stage = "land"
                self.land_xy = home[:2].copy()
            else:
                return np.array([home[0], home[1], self.rtl_alt])
        self.land_xy = home[:2].copy() if self.land_xy is None else self.land_xy
        return np.array([self.land_xy[0], self.land_xy[1], -1.0])

    def _physics(self, t: float) -> list[Out]:
        out: list[Out] = []
        dt = self.cfg.physics_dt_s
        while self.t_phys + dt <= t + 1e-12:
            self.t_phys += dt
            self.t = self.t_phys
            out += self._step(dt)
        return out

    def _step(self, dt: float) -> list[Out]:
        out: list[Out] = []
        now = self.t_phys
        if self._pos_controller_runs():
            self.pos_active_t = now
        if self.spool_until is not None and now >= self.spool_until:
            self.spool_until = None
            self.landed = False
            self.touchdown_t = None
        target = self._nav_target()
        v_old = self.copter.vel.copy()
        if target is None:
            if self.landed:
                self.copter.vel[:] = 0.0
                self.accel[:] = 0.0
            else:
                self.copter.limits = self._limits(None)
                self.copter.step(dt, None)
        else:
            self.copter.limits = self._limits(target)
            self.copter.step(dt, target)
        if self.taking_off and (self.takeoff_alt is None or self.copter.pos[2] >= self.takeoff_alt - 0.1):
            self.taking_off = False
        # ground
        if self.copter.pos[2] <= 0.02 and not self.landed and self.spool_until is None:
            if self.copter.vel[2] <= 0.05 and (self._landing() or target is None or target[2] <= 0.05):
                speed = -float(self.copter.vel[2])
                self.copter.pos[2] = 0.0
                self.copter.vel[:] = 0.0
                self.landed = True
                self.landed_since = now
                self.touchdown_t = now
                self.target = None
                self.takeoff_alt = None
                self.taking_off = False
                self.hold = None
                out.append((None, _text(SEVERITY_INFO, f"SIM Hit ground at {speed:.6f} m/s")))
        if self.copter.pos[2] < 0.0:
            self.copter.pos[2] = 0.0
            self.copter.vel[2] = max(0.0, self.copter.vel[2])
        # fence: never leave the AOI square (stop at the fence)
        f = self.cfg.fence
        if f is not None and self.param("FENCE_ENABLE") >= 0.5:
            for i, (lo, hi) in enumerate(((f[0], f[2]), (f[1], f[3]))):
                if self.copter.pos[i] < lo or self.copter.pos[i] > hi:
                    self.copter.pos[i] = min(max(self.copter.pos[i], lo), hi)
                    self.copter.vel[i] = 0.0
        self.accel = (self.copter.vel - v_old) / dt
        # yaw: face the destination while more than 2 m away (WP_YAW_BEHAVIOR "look at next
        # waypoint"; a small overshoot does not turn the copter round), slew-rate limited
        self.yaw_rate = 0.0
        if target is not None and math.hypot(target[0] - self.pos[0], target[1] - self.pos[1]) > 2.0:
            want = math.atan2(target[0] - self.pos[0], target[1] - self.pos[1])  # NED yaw: atan2(east, north)
            err = math.atan2(math.sin(want - self.yaw), math.cos(want - self.yaw))
            step = max(-YAW_SLEW_RADPS * dt, min(YAW_SLEW_RADPS * dt, err))
            self.yaw = (self.yaw + step) % (2 * math.pi)
            self.yaw_rate = step / dt
        # automatic disarm: after a landing, or armed on the ground without taking off
        if self.armed and self.landed and self.spool_until is None:
            if self.touchdown_t is not None and self._landing() and now - self.touchdown_t >= LAND_DETECT_S:
                out += self._disarm()
            elif self.param("DISARM_DELAY") > 0 and now - self.landed_since >= self.param("DISARM_DELAY"):
                out += self._disarm()
        return out

    # ------------------------------------------------------------------ failsafe
    def _failsafe(self, t: float) -> list[Out]:
        enable = int(self.param("FS_GCS_ENABLE"))
        if self.failsafe_gcs or enable == 0 or self.gcs_last_t is None or not self.armed:
            return []
        if t - self.gcs_last_t <= self.param("FS_GCS_TIMEOUT"):
            return []
        self.failsafe_gcs = True
        out: list[Out] = [(None, _text(SEVERITY_CRITICAL, "GCS Failsafe"))]
        if self.landed:
            return out + self._disarm()
        return out + self._set_mode(LAND if enable == 5 else RTL)

    # ------------------------------------------------------------------ mode / arm
    def _set_mode(self, mode: int) -> list[Out]:
        if mode == self.mode:
            return []
        self.mode = mode
        self.hold = None
        self.rtl_stage = ""
        self.land_xy = None
        self.vel_cmd = None
        if mode != GUIDED:
            self.target = None
            self.takeoff_alt = None
            self.taking_off = False
        if mode in (GUIDED, LOITER):
            self.pos_active_t = self.t
        return [(None, self.heartbeat())]  # one extra heartbeat at once (measured)

    def mode_change(self, mode: int) -> tuple[bool, list[Out]]:
        """Try to switch mode; (accepted, messages)."""
        if mode not in ARDUCOPTER_MODES:
            return False, [(None, _text(SEVERITY_WARNING, f"No such mode {mode}"))]
        if mode not in SIM_MODES:
            return False, [(None, _text(SEVERITY_WARNING, f"Mode change to {ARDUCOPTER_MODES[mode]} failed: not simulated"))]
        if self.armed and mode in (GUIDED, LOITER, RTL, LAND) and not self.ekf_ok:
            return False, [(None, _text(SEVERITY_WARNING, f"Mode change to {SIM_MODES[mode]} failed: requires position"))]
        return True, self._set_mode(mode)

    def prearm_failures(self) -> list[str]:
        """The "Arm: ..." texts an arming attempt would get now (empty: it arms)."""
        tm = self.cfg.timing
        if self.mode not in ARMABLE_MODES:
            return ["Arm: Mode not armable"]
        if self.t < 0.1 * tm.ekf_s:
            return ["Arm: EKF attitude is bad"]
        if not self.home_set:
            return ["Arm: AHRS: waiting for home"]
        if not self.ekf_ok:
            return ["Arm: Need Position Estimate"]
        return []

    def _arm(self, force: bool) -> tuple[int, list[Out]]:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        fails = [] if force else self.prearm_failures()
        if fails:
            return mavlink.MAV_RESULT_FAILED, [(None, _text(SEVERITY_CRITICAL, f)) for f in fails]
        self.armed = True
        self.landed_since = self.t
        self.touchdown_t = None
        out: list[Out] = [(None, _text(SEVERITY_INFO, "Arming motors"))]
        o = self.msg_origin()
        if o is not None:
            out.insert(0, (None, o))
        return mavlink.MAV_RESULT_ACCEPTED, out

    def _disarm(self) -> list[Out]:
        if not self.armed:
            return []
        self.armed = False
        self.spool_until = None
        self.takeoff_alt = None
        self.taking_off = False
        self.target = None
        self.vel_cmd = None
        self.hold = None
        if self.pos[2] > 0.0:  # forced in the air: it falls (not simulated): put it down
            self.copter.pos[2] = 0.0
        self.copter.vel[:] = 0.0
        self.landed = True
        return [(None, _text(SEVERITY_INFO, "Disarming motors"))]

    # ------------------------------------------------------------------ inputs
    def handle(self, link: int, msg: Any, t: float) -> list[Out]:
        """One decoded message from ``link`` at boot time ``t``."""
        out = self.advance(t)
        mtype = msg.get_type()
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is not None:
            out += handler(link, msg)
        return out

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.cfg.sysid) and tc in (0, self.cfg.compid)

    def _on_heartbeat(self, link: int, msg: Any) -> list[Out]:
        self.counters["heartbeats_in"] += 1
        # only the GCS's sysid counts for the GCS failsafe, never a companion (measured)
        if msg.get_srcSystem() == int(self.param("MAV_GCS_SYSID")) and not 191 <= msg.get_srcComponent() <= 194:
            self.gcs_last_t = self.t
            if self.failsafe_gcs:
                self.failsafe_gcs = False
                return [(None, _text(SEVERITY_CRITICAL, "GCS Failsafe Cleared"))]  # the mode stays (measured)
        return []

    def _ack(self, link: int, msg: Any, command: int, result: int) -> list[Out]:
        self.counters["acks"] += 1
        ack = mavlink.MAVLink_command_ack_message(command=command, result=result, progress=0, result_param2=0,
                                                  target_system=msg.get_srcSystem(),
                                                  target_component=msg.get_srcComponent())
        return [(link, ack)]

    def _on_command_long(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(link, msg, msg.command, p, None)

    def _on_command_int(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return self._command(link, msg, msg.command, p, msg.frame)

    def _command(self, link: int, msg: Any, cmd: int, p: tuple[float, ...], frame: int | None) -> list[Out]:
        """Every COMMAND_LONG / COMMAND_INT: exactly one ACK (measured), never IN_PROGRESS."""
        self.counters["commands"] += 1
        M = mavlink
        R_OK, R_FAIL, R_UNSUP, R_DENIED = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED, M.MAV_RESULT_UNSUPPORTED,
                                           M.MAV_RESULT_DENIED)
        before: list[Out] = []
        after: list[Out] = []
        result = R_UNSUP
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, int(p[0]), p[1]) if self.cfg.message_interval else R_UNSUP
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid == M.MAVLINK_MSG_ID_PARAM_VALUE:
                result = R_FAIL
            elif mid in REQUESTABLE:
                result = R_OK
                m = self.message(mid)
                if m is not None:  # HOME_POSITION before home: ACCEPTED, nothing sent (measured)
                    before.append((link, m))
            else:
                result = R_FAIL
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = R_OK
            before.append((link, self.msg_autopilot_version()))
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            m = self.msg_home()
            result = R_OK if m is not None else R_FAIL
            if m is not None:
                before.append((link, m))
        elif cmd == M.MAV_CMD_DO_SEND_BANNER:
            result = R_OK
            before += [(link, _text(SEVERITY_INFO, line)) for line in BANNER]
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                result, texts = self._arm(force=p[1] in FORCE_ARM_MAGIC)
                after += texts
            else:
                if self.landed or p[1] in FORCE_ARM_MAGIC:
                    result = R_OK
                    after += self._disarm()
                else:
                    result = R_FAIL
                    after.append((None, _text(SEVERITY_CRITICAL, "Disarm: vehicle is flying")))
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if self.armed and self.mode == GUIDED and self.landed and self.spool_until is None:
                self.takeoff_alt = max(float(p[6]), 1.0)
                self.taking_off = True
                self.target = None
                self.vel_cmd = None
                self.hold = None
                self.spool_until = self.t + self.cfg.timing.spool_s
                result = R_OK
            else:
                result = R_FAIL  # disarmed, not GUIDED or already flying: no text (measured)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok, msgs = self.mode_change(int(p[1]))
                result = R_OK if ok else R_FAIL
                after += msgs
            else:
                result = R_UNSUP
        elif cmd == M.MAV_CMD_NAV_LAND:
            ok, msgs = self.mode_change(LAND)
            result = R_OK if ok else R_FAIL
            after += msgs
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.home is None:
                result = R_FAIL
            else:
                ok, msgs = self.mode_change(RTL)
                result = R_OK if ok else R_FAIL
                after += msgs
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            result, msgs = self._reposition(p, frame)
            after += msgs
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self.speed_override = float(p[1])
                result = R_OK
            elif p[1] == -2 or p[1] == 0:
                self.speed_override = None
                result = R_OK
            else:
                result = R_DENIED
        return before + self._ack(link, msg, cmd, result) + after

    def _set_interval(self, link: int, msg_id: int, interval_us: float) -> int:
        ls = self.links.get(link)
        if ls is None:
            return mavlink.MAV_RESULT_FAILED
        if msg_id not in STREAMABLE:
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            ls.intervals.pop(msg_id, None)
            ls.next_t.pop(msg_id, None)
            return mavlink.MAV_RESULT_ACCEPTED
        interval = 1.0 if interval_us == 0 else max(interval_us * 1e-6, 0.002)
        ls.intervals[msg_id] = interval
        ls.next_t[msg_id] = self.t  # flows at once (measured for GLOBAL_POSITION_INT)
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> tuple[int, list[Out]]:
        M = mavlink
        out: list[Out] = []
        if self.mode != GUIDED:
            if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_DENIED, out
            ok, msgs = self.mode_change(GUIDED)
            out += msgs
            if not ok:
                return M.MAV_RESULT_FAILED, out
        if not self.armed or self.landed:
            return M.MAV_RESULT_FAILED, out
        if frame is None:  # COMMAND_LONG: degrees, altitude AMSL (MAV_FRAME_GLOBAL)
            lat, lon = p[4], p[5]
        else:
            lat, lon = p[4] * 1e-7, p[5] * 1e-7
        alt = p[6]
        if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
            return M.MAV_RESULT_DENIED, out
        x, y, _ = self.frame.wgs84_to_aoi(lat, lon)
        if not math.isfinite(alt):
            z = float(self.pos[2])
        elif frame is None or frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            z = alt - self.frame.alt_m
        else:
            z = alt
        out += self._set_target(np.array([x, y, z]))
        return M.MAV_RESULT_ACCEPTED, out

    def _set_target(self, target: np.ndarray) -> list[Out]:
        t = self._fenced(target)
        out: list[Out] = []
        if not np.allclose(t, target) and self.t >= self.fence_warned_t + 5.0:
            self.fence_warned_t = self.t
            out.append((None, _text(SEVERITY_WARNING, "Fence: target outside the AOI, stopping at the fence")))
        self.target = t
        self.vel_cmd = None
        self.hold = None
        if not self.landed:
            self.taking_off = False
        self.counters["targets"] += 1
        return out

    def _on_set_mode(self, link: int, msg: Any) -> list[Out]:
        if msg.target_system not in (0, self.cfg.sysid):
            return []
        _, msgs = self.mode_change(int(msg.custom_mode))  # no ACK, ever (measured)
        return msgs

    def _type_mask_position(self, mask: int) -> tuple[bool, bool]:
        M = mavlink
        pos_ignored = mask & (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
                              M.POSITION_TARGET_TYPEMASK_Z_IGNORE) == 0b111
        vel_ignored = mask & (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                              M.POSITION_TARGET_TYPEMASK_VZ_IGNORE) == 0b111000
        return not pos_ignored, not vel_ignored

    def _on_set_position_target_global_int(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or self.mode != GUIDED:
            return []  # ignored outside GUIDED, never ACKed (measured)
        M = mavlink
        use_pos, use_vel = self._type_mask_position(msg.type_mask)
        if use_pos:
            x, y, _ = self.frame.wgs84_to_aoi(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
            if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
                z = msg.alt - self.frame.alt_m
            else:  # RELATIVE_ALT (6/3) and TERRAIN_ALT (11/10): flat ground at home
                z = msg.alt
            return self._set_target(np.array([float(x), float(y), float(z)]))
        if use_vel:
            self._set_velocity(np.array([msg.vy, msg.vx, -msg.vz], dtype=float))
        return []

    def _on_set_position_target_local_ned(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or self.mode != GUIDED:
            return []
        M = mavlink
        use_pos, use_vel = self._type_mask_position(msg.type_mask)
        home = self.home if self.home is not None else np.array([self.pos[0], self.pos[1], 0.0])
        fr = msg.coordinate_frame
        if use_pos:
            n, e, d = msg.x, msg.y, msg.z
            if fr == M.MAV_FRAME_LOCAL_NED:
                tgt = np.array([home[0] + e, home[1] + n, -d])
            elif fr in (M.MAV_FRAME_LOCAL_OFFSET_NED,):
                tgt = self.pos + np.array([e, n, -d])
            elif fr in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
                c, s = math.cos(self.yaw), math.sin(self.yaw)
                dn, de = n * c - e * s, n * s + e * c
                tgt = self.pos + np.array([de, dn, -d])
            else:
                return []
            return self._set_target(tgt)
        if use_vel:
            vn, ve, vd = msg.vx, msg.vy, msg.vz
            if fr in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
                c, s = math.cos(self.yaw), math.sin(self.yaw)
                vn, ve = vn * c - ve * s, vn * s + ve * c
            self._set_velocity(np.array([ve, vn, -vd], dtype=float))
        return []

    def _set_velocity(self, v: np.ndarray) -> None:
        self.vel_cmd = v
        self.vel_cmd_t = self.t
        self.target = None
        self.hold = None

    def _on_request_data_stream(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or link not in self.links:
            return []
        ls = self.links[link]
        groups = list(DATA_STREAMS) if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        for g in groups:
            for mid in DATA_STREAMS.get(g, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    ls.intervals[mid] = 1.0 / msg.req_message_rate
                    ls.next_t[mid] = self.t
                else:
                    ls.intervals.pop(mid, None)
                    ls.next_t.pop(mid, None)
        return []

    def _on_param_request_read(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        names = sorted(self.params)
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                return [(link, self.param_value(names[msg.param_index], msg.param_index))]
            return []
        if pid in self.params:
            return [(link, self.param_value(pid))]  # param_index 65535 (measured)
        return []  # unknown name: no reply (measured)

    def _on_param_request_list(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        return [(link, self.param_value(n, i)) for i, n in enumerate(sorted(self.params))]

    def _on_param_set(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if pid not in self.params or not math.isfinite(msg.param_value):
            return []
        ptype = self.params[pid][1]
        self.params[pid] = (_cast(msg.param_value, ptype), ptype)
        return [(None, self.param_value(pid))]

    def _on_timesync(self, link: int, msg: Any) -> list[Out]:
        if msg.tc1 != 0:
            return []
        return [(link, mavlink.MAVLink_timesync_message(tc1=int(self.t * 1e9), ts1=msg.ts1))]

    # mission protocol (home is item 0, as ArduPilot keeps it; no AUTO flight)
    def _mission_item(self, seq: int, mission_type: int) -> Any:
        M = mavlink
        if seq == 0:
            lat, lon = (self._latlon(self.home[0], self.home[1]) if self.home is not None else (0, 0))
            return M.MAVLink_mission_item_int_message(0, 0, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                      0, 0, 0, 0, lat, lon, float(self.frame.alt_m), mission_type)
        it = self.mission[seq - 1]
        return M.MAVLink_mission_item_int_message(0, 0, seq, it.frame, it.command, 0, it.autocontinue, it.param1,
                                                  it.param2, it.param3, it.param4, it.x, it.y, it.z, mission_type)

    def _on_mission_request_list(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        mt = getattr(msg, "mission_type", 0)
        count = 1 + len(self.mission) if mt == mavlink.MAV_MISSION_TYPE_MISSION else 0
        return [(link, mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, mt))]

    def _on_mission_request_int(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        mt = getattr(msg, "mission_type", 0)
        if mt == mavlink.MAV_MISSION_TYPE_MISSION and 0 <= msg.seq <= len(self.mission):
            m = self._mission_item(msg.seq, mt)
            m.target_system, m.target_component = msg.get_srcSystem(), msg.get_srcComponent()
            return [(link, m)]
        return [(link, mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                           mavlink.MAV_MISSION_INVALID_SEQUENCE, mt))]

    _on_mission_request = _on_mission_request_int

    def _on_mission_clear_all(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        mt = getattr(msg, "mission_type", 0)
        if mt == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission = []
        return [(link, mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                           mavlink.MAV_MISSION_ACCEPTED, mt))]

    def _on_mission_count(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or link not in self.links:
            return []
        mt = getattr(msg, "mission_type", 0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.count == 0:
            if mt == mavlink.MAV_MISSION_TYPE_MISSION:
                self.mission = []
            return [(link, mavlink.MAVLink_mission_ack_message(*src, mavlink.MAV_MISSION_ACCEPTED, mt))]
        self.links[link].upload = {"count": msg.count, "items": [], "type": mt, "src": src}
        return [(link, mavlink.MAVLink_mission_request_int_message(*src, 0, mt))]

    def _on_mission_item_int(self, link: int, msg: Any) -> list[Out]:
        ls = self.links.get(link)
        if ls is None or ls.upload is None or not self._for_us(msg):
            return []
        up = ls.upload
        if msg.seq != len(up["items"]):
            return [(link, mavlink.MAVLink_mission_request_int_message(*up["src"], len(up["items"]), up["type"]))]
        up["items"].append(msg)
        if len(up["items"]) < up["count"]:
            return [(link, mavlink.MAVLink_mission_request_int_message(*up["src"], len(up["items"]), up["type"]))]
        ls.upload = None
        if up["type"] == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission = up["items"][1:]  # item 0 is home
        return [(link, mavlink.MAVLink_mission_ack_message(*up["src"], mavlink.MAV_MISSION_ACCEPTED, up["type"]))]

    _on_mission_item = _on_mission_item_int


# --------------------------------------------------------------------------- the server
def _signing_timestamp() -> int:
    return int(max(0.0, time.time() - 1420070400) * 100_000)


@dataclass
class _Client:
    link: int
    kind: str                      # "tcp" | "udp"
    sock: socket.socket
    mav: Any
    addr: tuple[str, int] | None = None
    out: bytearray = field(default_factory=bytearray)


class AutopilotServer:
    """Sockets around one :class:`SimAutopilot`: a multi-client TCP server and UDP outs.

    Real time times ``speedup``: boot time = (monotonic - start) * speedup. Single
    threaded: :meth:`poll` waits on every socket until the next output is due.

    ``on_send(link, msg, t_wall)`` / ``on_recv(link, msg, t_wall)`` hooks, if set, see
    every message (benchmarks time the wire with them).
    """

    def __init__(self, core: SimAutopilot, listen: tuple[str, int] | None, outs: tuple[tuple[str, int], ...] = (),
                 speedup: float = 1.0, signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if speedup <= 0:
            raise AutopilotError(f"--speedup must be positive, got {speedup}")
        self.core = core
        self.speedup = speedup
        self.signing_key = signing_key
        self.clock = clock
        self.t0 = clock()
        self.clients: dict[int, _Client] = {}
        self._by_fd: dict[int, _Client] = {}
        self._next_link = 0
        self.rejected = 0
        self.on_send: Callable[[int, Any, float], None] | None = None
        self.on_recv: Callable[[int, Any, float], None] | None = None
        self.listener: socket.socket | None = None
        if listen is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(listen)
            except OSError as exc:
                s.close()
                raise AutopilotError(f"--listen tcp:{listen[0]}:{listen[1]}: {exc.strerror or exc}") from None
            s.listen(8)
            s.setblocking(False)
            self.listener = s
        for host, port in outs:
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            u.setblocking(False)
            self._add_client("udp", u, (host, port))

    @property
    def address(self) -> tuple[str, int] | None:
        return None if self.listener is None else self.listener.getsockname()[:2]

    def sim_time(self) -> float:
        return (self.clock() - self.t0) * self.speedup

    def _make_mav(self, link: int) -> Any:
        mav = mavlink.MAVLink(None, srcSystem=self.core.cfg.sysid, srcComponent=self.core.cfg.compid)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = link % 256
            mav.signing.timestamp = _signing_timestamp()
            mav.signing.allow_unsigned_callback = lambda _m, _id: False
        return mav

    def _add_client(self, kind: str, sock: socket.socket, addr: tuple[str, int] | None) -> _Client:
        link = self._next_link
        self._next_link += 1
        c = _Client(link, kind, sock, self._make_mav(link), addr)
        self.clients[link] = c
        self._by_fd[sock.fileno()] = c
        self.core.add_link(link)
        log.info("link %d: %s %s", link, kind, addr)
        return c

    def _drop(self, c: _Client) -> None:
        self.core.remove_link(c.link)
        self.clients.pop(c.link, None)
        self._by_fd.pop(c.sock.fileno(), None)
        try:
            c.sock.close()
        except OSError:
            pass
        log.info("link %d closed", c.link)

    def dispatch(self, outs: list[Out]) -> None:
        now = self.clock()
        for link, msg in outs:
            targets = list(self.clients.values()) if link is None else [self.clients[link]] if link in self.clients else []
            for c in targets:
                buf = msg.pack(c.mav)
                c.mav.seq = (c.mav.seq + 1) % 256
                if self.on_send is not None:
                    self.on_send(c.link, msg, now)
                if c.kind == "udp":
                    try:
                        c.sock.sendto(buf, c.addr)
                    except OSError:
                        pass
                else:
                    c.out += buf
        for c in list(self.clients.values()):
            if c.kind == "tcp" and c.out:
                self._flush(c)

    def _flush(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        del c.out[:n]
        if len(c.out) > 4 << 20:
            self._drop(c)  # a client that stopped reading

    def _receive(self, c: _Client) -> None:
        try:
            if c.kind == "udp":
                data, addr = c.sock.recvfrom(65536)
            else:
                data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            if c.kind == "tcp":
                self._drop(c)
            return
        if not data:
            self._drop(c)
            return
        msgs = c.mav.parse_buffer(data) or []
        now = self.clock()
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            if self.on_recv is not None:
                self.on_recv(c.link, m, now)
            self.dispatch(self.core.handle(c.link, m, self.sim_time()))
        self.rejected = sum(cl.mav.signing.reject_count for cl in self.clients.values())

    def poll(self, max_wait_s: float = 0.05) -> None:
        """Advance the vehicle, then wait for input or the next output due."""
        t = self.sim_time()
        self.dispatch(self.core.advance(t))
        wait = min(max_wait_s, max(0.0, (self.core.next_due() - t) / self.speedup))
        rlist = [c.sock for c in self.clients.values()]
        if self.listener is not None:
            rlist.append(self.listener)
        wlist = [c.sock for c in self.clients.values() if c.kind == "tcp" and c.out]
        try:
            r, w, _ = select.select(rlist, wlist, [], wait)
        except (InterruptedError, ValueError):
            return
        for s in r:
            if s is self.listener:
                try:
                    conn, addr = s.accept()
                except (BlockingIOError, OSError):
                    continue
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._add_client("tcp", conn, addr)
                continue
            c = self._by_fd.get(s.fileno())
            if c is not None:
                self._receive(c)
        for s in w:
            c = self._by_fd.get(s.fileno())
            if c is not None:
                self._flush(c)

    def serve_forever(self, stop: threading.Event | None = None) -> None:
        stop = stop or threading.Event()
        while not stop.is_set():
            self.poll()

    def close(self) -> None:
        for c in list(self.clients.values()):
            self._drop(c)
        if self.listener is not None:
            self.listener.close()
            self.listener = None


# --------------------------------------------------------------------------- the shell
DEFAULT_ORIGIN = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home (CMAC)


def _parse_listen(text: str, flag: str = "--listen") -> tuple[str, int]:
    t = text.strip()
    if t.lower().startswith("tcp:"):
        t = t[4:]
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", t
    if not port.isdigit() or not 0 < int(port) < 65536 or (sep and not host):
        raise AutopilotError(f"{flag} {text!r}: expected tcp:HOST:PORT, HOST:PORT or PORT (1-65535)")
    return host, int(port)


def _parse_out(text: str) -> tuple[str, int]:
    t = text.strip()
    for pre in ("udp:", "udpout:"):
        if t.lower().startswith(pre):
            t = t[len(pre):]
            break
    host, sep, port = t.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise AutopilotError(f"--out {text!r}: expected udp:HOST:PORT with a port in 1-65535")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim.autopilot",
        description="A simulated ArduCopter on MAVLink (serves like SITL's SERIAL0: TCP 5760 + 10*id).")
    p.add_argument("--id", type=int, required=True, help="sensor id (the scenario's UAV); default port 5760 + 10*id")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML: start position, limits, origin, AOI geofence")
    p.add_argument("--listen", metavar="ADDR", help="TCP to serve on: tcp:HOST:PORT (default tcp:127.0.0.1:5760+10*id)")
    p.add_argument("--out", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also send to a UDP peer, like SITL/MAVProxy --out (repeatable)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulation speed factor, like SITL's (default 1)")
    p.add_argument("--x-m", type=float, help="start/home x (east) in the AOI frame (default: the scenario sensor's)")
    p.add_argument("--y-m", type=float, help="start/home y (north) in the AOI frame")
    p.add_argument("--origin", metavar="LAT,LON,ALT",
                   help="geodetic origin of the AOI frame without a scenario (default SITL's CMAC home)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (MAV_SYSID, default 1)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes): sign all, reject unsigned")
    p.add_argument("--ekf-ready-s", type=float, default=2.0,
                   help="boot time until the EKF has a position and arming works (default 2; SITL measured 41.8)")
    p.add_argument("--gps-s", type=float, help="boot time of the first GPS fix (default ekf_ready * 10/41.8)")
    p.add_argument("--home-s", type=float, help="boot time of home/EKF origin (default ekf_ready * 20/41.8)")
    p.add_argument("--spool-s", type=float, default=1.0, help="takeoff spool-up before climbing (default 1; SITL 3.9)")
    p.add_argument("--sitl-timing", action="store_true", help="use the measured SITL boot timing (10/20/41.8/3.9 s)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at boot, e.g. FS_GCS_ENABLE=1 (repeatable)")
    add_common_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> tuple[AutopilotConfig, tuple[str, int], tuple[tuple[str, int], ...],
                                                        bytes | None]:
    """Validate the flags (raises AutopilotError / ScenarioError with one line)."""
    from protocol.scenario import load

    if args.id < 0 or args.id > 100_000:
        raise AutopilotError(f"--id {args.id}: expected a sensor id in 0-100000")
    if not args.speedup > 0 or not math.isfinite(args.speedup):
        raise AutopilotError(f"--speedup {args.speedup}: expected a positive number")
    if not 1 <= args.sysid <= 255:
        raise AutopilotError(f"--sysid {args.sysid}: expected 1-255")
    limits = CopterLimits()
    fence = None
    x, y = 0.0, 0.0
    if args.scenario:
        sc = load(args.scenario)
        s = sc.sensor(args.id)
        if s.is_ugv:
            raise AutopilotError(f"--id {args.id}: sensor {args.id} of {args.scenario} is a UGV; "
                                 f"the autopilot flies UAVs ({[u.id for u in sc.uavs]})")
        frame = GeoFrame.from_origin(sc.aoi.origin)
        limits = CopterLimits(v_max_mps=s.v_max_mps, climb_rate_mps=s.climb_rate_mps, accel_max_mps2=s.accel_max_mps2)
        fence = (0.0, 0.0, sc.aoi.size_m, sc.aoi.size_m)
        x, y = s.x_m, s.y_m
    else:
        lat, lon, alt = DEFAULT_ORIGIN
        if args.origin:
            try:
                parts = [float(v) for v in args.origin.split(",")]
                lat, lon = parts[0], parts[1]
                alt = parts[2] if len(parts) > 2 else 0.0
                if len(parts) > 3 or not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    raise ValueError
            except (ValueError, IndexError):
                raise AutopilotError(f"--origin {args.origin!r}: expected LAT,LON[,ALT] in degrees and metres") from None
        frame = GeoFrame(lat, lon, alt)
    if args.origin and args.scenario:
        raise AutopilotError("--origin: the scenario gives the origin; use one or the other")
    x = args.x_m if args.x_m is not None else x
    y = args.y_m if args.y_m is not None else y
    if args.sitl_timing:
        timing = BootTiming.sitl()
    else:
        if args.ekf_ready_s < 0:
            raise AutopilotError(f"--ekf-ready-s {args.ekf_ready_s}: expected >= 0")
        base = BootTiming.scaled(args.ekf_ready_s, args.spool_s)
        timing = replace(base, gps_s=base.gps_s if args.gps_s is None else args.gps_s,
                         home_s=base.home_s if args.home_s is None else args.home_s)
    params = []
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params.append((name.strip().upper(), float(value)))
        except ValueError:
            raise AutopilotError(f"--param {item!r}: expected NAME=NUMBER") from None
        if not sep:
            raise AutopilotError(f"--param {item!r}: expected NAME=NUMBER")
    cfg = AutopilotConfig(frame=frame, start_x_m=float(x), start_y_m=float(y), limits=limits, fence=fence, timing=timing,
                          sysid=args.sysid, params=tuple(params), speedup=args.speedup)
    default_params(cfg)  # validates --param names
    listen = _parse_listen(args.listen) if args.listen else ("127.0.0.1", 5760 + 10 * args.id)
    outs = tuple(_parse_out(o) for o in args.out)
    key = None
    if args.signing_key:
        from bridge.mavlink_io import load_signing_key
        key = load_signing_key(args.signing_key)
    return cfg, listen, outs, key


def main(argv: list[str] | None = None) -> int:
    from protocol.cli import UsageError

    args = build_parser().parse_args(argv)
    setup_logging(args.verbose, args.quiet)
    try:
        cfg, listen, outs, key = config_from_args(args)
        server = AutopilotServer(SimAutopilot(cfg), listen, outs, cfg.speedup, key)
    except AutopilotError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()

    def on_signal(_sig: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    host, port = server.address or listen
    outs_txt = "".join(f", out udp:{h}:{p}" for h, p in outs)
    print(f"sim.autopilot id {args.id}: sysid {cfg.sysid} listening on tcp:{host}:{port}{outs_txt} "
          f"(speedup {cfg.speedup:g}, EKF ready at boot {cfg.timing.ekf_s:g} s{', signed' if key else ''})", flush=True)
    try:
        server.serve_forever(stop)
    finally:
        server.close()
    return 0


def run() -> None:
    """Console script ``mtt-autopilot``."""
    run_main(main)


if __name__ == "__main__":
    run()
