"""The PX4 personality: a PX4 multicopter (SIH quadrotor) on the same MAVLink services.

What differs from the simulated ArduCopter, each as measured on PX4 SITL (SIH, upstream main
d35c5f4a; ``tests/data/px4``):

* HEARTBEAT autopilot 12, type 2, **strictly 1 Hz, never an extra one**; custom_mode =
  main << 16 | sub << 24 (Hold = AUTO.LOITER 0x03040000, the boot mode; AUTO.TAKEOFF,
  AUTO.LAND, AUTO.MISSION, OFFBOARD 0x00060000, POSCTL 0x00030000). DO_SET_MODE(1, main,
  sub): ArduCopter's (1, 4) lands in AUTO.MISSION; an unknown main mode is accepted and
  changes nothing; (1, 4, 99) is 1 "Unsupported auto mode". SET_MODE is ACKed (command 176)
  and works sent to system 0. system_status 0 while disarmed and not armable in the mode,
  3 armable, 4 armed, 5 armed in a failsafe.
* **Commands to system 0 are dropped without an ACK** (except REQUEST_AUTOPILOT_CAPABILITIES);
  one ACK per command otherwise. DO_SEND_BANNER is UNSUPPORTED; REQUEST_DATA_STREAM ignored.
* **~405 messages/s unasked** on every link (ATTITUDE ~100 Hz, GLOBAL_POSITION_INT 50 Hz, ...:
  :data:`PX4_DEFAULT_RATES_HZ`); SET_MESSAGE_INTERVAL is obeyed at once (-1 off, 0 default).
  GLOBAL_POSITION_INT is not sent before the position is valid.
* **STATUSTEXT only toward a link that had a HEARTBEAT of type 6 (GCS) within 2.5 s**; a text
  under 5 s old is delivered late when such a heartbeat arrives. Texts end in a tab; over 50
  characters they come in two chunks.
* Arming: **1 TEMPORARILY_REJECTED** + "Arming denied: Resolve system health failures first"
  until armable (the PREARM_CHECK bit of SYS_STATUS health, in the current mode: not in
  MISSION without a mission, not in OFFBOARD without fresh setpoints). Armed on the ground
  without a takeoff it disarms after COM_DISARM_PRFLT (measured 11.1 s for 10):
  "Disarmed by auto preflight disarming".
* **OFFBOARD** needs setpoints (SET_POSITION_TARGET_GLOBAL_INT frame 5 AMSL, or _LOCAL_NED):
  armed, the switch is refused (1) without one fresher than COM_OF_LOSS_T; when they stop for
  COM_OF_LOSS_T it fails over ("Failsafe activated", 1.02 s measured) to POSCTL, which sinks
  without sticks (COM_OBL_RC_ACT 5: Hold), and returns to OFFBOARD by itself when they resume.
  Arming in OFFBOARD with a raised setpoint is the takeoff.
* **NAV_TAKEOFF p7 is AMSL** (NaN: MIS_TAKEOFF_ALT above home): a relative 10 m gives "Already
  higher than takeoff altitude" and no climb; accepted disarmed too (mode AUTO.TAKEOFF).
  DO_REPOSITION needs param 2 bit 0 (else 3 UNSUPPORTED), takes z as AMSL, stays in Hold.
  NAV_LAND: "Landing at current position", "Landing detected", "Disarmed by landing" 2 s
  later, and the mode returns to the one before LAND.
* **Parameters**: real param_index, INT32 values bytewise in the float; a PARAM_SET whose
  param_type is not the parameter's is silently dropped.
* **UDP**: served like SITL instance i's onboard link -- sending from 14580 + i to 14540 + i,
  answering only the first address it heard (:class:`sim.autopilot.server.AutopilotServer`).

Not simulated: EVENT / CURRENT_MODE and the other messages pymavlink's dialect lacks, the
GCS link on 18570 + i, home altitude drift, the frame-6 altitude bias (zero here: home is the
origin), missions, RC, velocity and attitude setpoints, the mission-computer-lost warnings.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.autopilots import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    px4_custom_mode,
    px4_param_int32,
    px4_param_value,
)
from sim.autopilot import SimAutopilot
from sim.autopilot.config import AutopilotConfig, AutopilotError
from sim.autopilot.params import P_INT32, P_REAL32
from sim.autopilot.rover import chunked_texts
from sim.autopilot.vehicle import Out
from sim.copter import CopterLimits

M = mavlink


#: custom_mode of PX4 main mode ``main``, sub mode ``sub`` (main << 16 | sub << 24): the table the bridge reads too
px4_mode = px4_custom_mode
MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_LAND = PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_LAND
HOLD = px4_mode(MAIN_AUTO, SUB_LOITER)
TAKEOFF = px4_mode(MAIN_AUTO, SUB_TAKEOFF)
LAND = px4_mode(MAIN_AUTO, SUB_LAND)
MISSION = px4_mode(MAIN_AUTO, SUB_MISSION)
OFFBOARD = px4_mode(MAIN_OFFBOARD)
POSCTL = px4_mode(MAIN_POSCTL)
MODE_NAMES = {HOLD: "Hold", TAKEOFF: "Takeoff", LAND: "Land", MISSION: "Mission", OFFBOARD: "Offboard",
              POSCTL: "Position"}
#: base_mode (disarmed, armed) per mode, measured; OFFBOARD disarmed is 1 without setpoints, 17 with
BASE_MODE = {HOLD: (29, 157), TAKEOFF: (29, 157), LAND: (29, 157), MISSION: (29, 157), OFFBOARD: (17, 145),
             POSCTL: (81, 209)}
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK
SENSORS_PRESENT, SENSORS_ENABLED = 0x200402F, 0x201402F
GCS_HEARTBEAT_S = 2.5      # a link gets STATUSTEXT while it had a type-6 heartbeat this recently
TEXT_HOLD_S = 5.0          # texts this young are delivered late to a link that turns GCS
PRFLT_EXTRA_S = 1.1        # measured 11.1 s for COM_DISARM_PRFLT 10
LAND_DETECT_S = 2.2        # touchdown -> "Landing detected" (measured +22 / +24.2 s)
TAKEOFF_DETECT_S = 0.8     # climb commanded -> "Takeoff detected" (measured 0.8-1.9 s)
POSCTL_SINK_MPS = 0.6      # POSCTL without sticks sinks (measured up to 0.8 m/s)

#: what PX4 SIH streams on its onboard link unasked (msg/s measured over 10 s; 405 in all)
PX4_DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0, M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_TIMESYNC: 10.0, M.MAVLINK_MSG_ID_ALTITUDE: 10.0, M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0, M.MAVLINK_MSG_ID_VFR_HUD: 10.0, M.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0, M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0, M.MAVLINK_MSG_ID_PING: 1.0,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5, M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_VIBRATION: 0.5,
}


#: PROTOCOL_VERSION and CURRENT_MODE: PX4 sends them, pymavlink's dialect cannot encode them; their
#: requests are accepted as PX4 accepts them (recorded ACK 0), and nothing is sent
UNENCODABLE = frozenset({300, 436})


def int32_as_float(value: float) -> float:
    """An INT32 parameter as PX4 sends it: the int's four bytes in the float field (PARAM_ENCODE_BYTEWISE).

    >>> int32_as_float(1), float_as_int32(int32_as_float(-1))   # 1 reads as the smallest denormal (measured)
    (1.401298464324817e-45, -1)
    """
    return px4_param_int32(int(value))


def float_as_int32(value: float) -> int:
    return int(px4_param_value(value, P_INT32))


def px4_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
    """The measured stock values (SIH quadrotor); climb and acceleration from the scenario's UAV when given.

    The horizontal speeds are the stock ones, as read from the real PX4 (MPC_XY_CRUISE 5, MPC_XY_VEL_MAX 12),
    not the scenario's v_max: a PX4 knows nothing of the scenario, and OFFBOARD flies at MPC_XY_VEL_MAX until
    a companion lowers it (the bridge sets it to v_max; bridge/autopilots/px4.py).
    """
    lim = cfg.limits
    p: dict[str, tuple[float, int]] = {
        "COM_DISARM_LAND": (2.0, P_REAL32), "COM_DISARM_PRFLT": (10.0, P_REAL32), "COM_DL_LOSS_T": (10.0, P_INT32),
        "COM_FAIL_ACT_T": (5.0, P_REAL32), "COM_OBC_LOSS_T": (5.0, P_REAL32), "COM_OBL_RC_ACT": (0.0, P_INT32),
        "COM_OF_LOSS_T": (1.0, P_REAL32), "COM_RC_IN_MODE": (1.0, P_INT32), "COM_TAKEOFF_ACT": (0.0, P_INT32),
        "MAV_COMP_ID": (float(cfg.compid), P_INT32), "MAV_FWDEXTSP": (1.0, P_INT32),
        "MAV_SYS_ID": (float(cfg.sysid), P_INT32), "MIS_TAKEOFF_ALT": (2.5, P_REAL32),
        "MPC_ACC_HOR": (lim.accel_max_mps2, P_REAL32), "MPC_LAND_SPEED": (0.7, P_REAL32),
        "MPC_TKO_SPEED": (1.5, P_REAL32), "MPC_XY_CRUISE": (5.0, P_REAL32),
        "MPC_XY_VEL_MAX": (12.0, P_REAL32), "MPC_Z_VEL_MAX_DN": (1.5, P_REAL32),
        "MPC_Z_VEL_MAX_UP": (lim.climb_rate_mps, P_REAL32), "NAV_ACC_RAD": (2.0, P_REAL32),
        "NAV_DLL_ACT": (0.0, P_INT32), "SDLOG_MODE": (-1.0, P_INT32), "SYS_AUTOSTART": (10040.0, P_INT32),
    }
    for name, value in cfg.params:
        if name not in p:
            raise AutopilotError(f"--param {name}: unknown PX4 parameter (known: {', '.join(sorted(p))})",
                                 "--param", name)
        p[name] = (float(value), p[name][1])
    return p


def px4_text(severity: int, message: str, text_id: int) -> list[Any]:
    """A PX4 STATUSTEXT: tab-terminated, in 50-character chunks sharing ``id`` when longer."""
    return chunked_texts(severity, message + "\t", text_id)


class Px4Autopilot(SimAutopilot):
    """The simulated PX4 multicopter: :class:`SimAutopilot`'s services and point mass with PX4's rules."""

    GUIDED_MODE = OFFBOARD
    CAPABILITIES = 0xE8FF & ~0x20   # measured 0xE8FF (PARAM_ENCODE_BYTEWISE among them); FTP not simulated
    FLIGHT_SW_VERSION = 0x000000FF
    BANNER = ()
    STREAMABLE = frozenset(PX4_DEFAULT_RATES_HZ) | frozenset({M.MAVLINK_MSG_ID_SCALED_IMU,
                                                              M.MAVLINK_MSG_ID_EKF_STATUS_REPORT})

    def __init__(self, cfg: AutopilotConfig) -> None:
        super().__init__(cfg)
        self.mode = HOLD
        self.mode_before_land = HOLD
        self.intended = HOLD
        self.sp: np.ndarray | None = None          # last OFFBOARD setpoint (AOI, z above home)
        self.sp_t = -math.inf
        self.failsafe_offboard = False
        self.gcs_hb: dict[int, float] = {}         # link -> last type-6 heartbeat
        self.recent_texts: list[tuple[float, Any]] = []
        self.text_id = 0
        self.takeoff_detected_at: float | None = None
        self.land_detected = False
        self.already_higher = False
        self.ping_seq = 0
        self.next_stat = math.inf   # no ArduPilot-style STAT_RUNTIME pushes

    @staticmethod
    def default_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
        return px4_params(cfg)

    # ------------------------------------------------------------------ identity and state
    def _sp_fresh(self) -> bool:
        return self.t - self.sp_t <= self.param("COM_OF_LOSS_T")

    def armable(self) -> bool:
        """The pre-arm check in the current mode (the SYS_STATUS PREARM_CHECK health bit)."""
        if not self.ekf_ok or self.mode == MISSION:
            return False
        return not (self.mode == OFFBOARD and not self._sp_fresh())

    def base_mode(self) -> int:
        dis, arm = BASE_MODE.get(self.mode, (29, 157))
        if self.mode == OFFBOARD and not self.armed and not self._sp_fresh():
            dis = 1
        return arm if self.armed else dis

    def system_status(self) -> int:
        if self.armed:
            return 5 if self.failsafe_offboard else 4
        return 3 if self.armable() else 0

    def heartbeat(self) -> Any:
        return M.MAVLink_heartbeat_message(type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4,
                                           base_mode=self.base_mode(), custom_mode=self.mode,
                                           system_status=self.system_status(), mavlink_version=3)

    def add_link(self, link: int) -> None:
        super().add_link(link)
        ls = self.links[link]
        for mid, hz in PX4_DEFAULT_RATES_HZ.items():
            ls.intervals[mid] = 1.0 / hz
            ls.next_t[mid] = self.t

    def remove_link(self, link: int) -> None:
        super().remove_link(link)
        self.gcs_hb.pop(link, None)

    def _boot_event(self, name: str) -> list[Out]:
        if name == "home":
            self.home = np.array([self.pos[0], self.pos[1], 0.0])
            return [(None, self.msg_origin())]
        return []  # PX4 sends no boot texts

    # ------------------------------------------------------------------ texts: only to GCS-type links
    def _text(self, severity: int, message: str) -> list[Out]:
        self.text_id = self.text_id % 255 + 1
        return [(None, m) for m in px4_text(severity, message, self.text_id)]

    def _route(self, outs: list[Out]) -> list[Out]:
        routed: list[Out] = []
        fresh = [lk for lk, t in self.gcs_hb.items() if self.t - t <= GCS_HEARTBEAT_S]
        for link, msg in outs:
            if msg.get_type() != "STATUSTEXT":
                routed.append((link, msg))
                continue
            self.recent_texts.append((self.t, msg))
            routed += [(lk, msg) for lk in fresh if link is None or lk == link]
        self.recent_texts = [(t, m) for t, m in self.recent_texts if self.t - t < TEXT_HOLD_S]
        return routed

    def handle(self, link: int, msg: Any, t: float) -> list[Out]:
        return self._route(super().handle(link, msg, t))

    def advance(self, t: float) -> list[Out]:
        return self._route(super().advance(t))

    def _on_heartbeat(self, link: int, msg: Any) -> list[Out]:
        self.counters["heartbeats_in"] += 1
        if msg.type != M.MAV_TYPE_GCS:
            return []
        was = self.t - self.gcs_hb.get(link, -math.inf) <= GCS_HEARTBEAT_S
        self.gcs_hb[link] = self.t
        if was:
            return []
        return [(link, m) for t, m in self.recent_texts if self.t - t < TEXT_HOLD_S]  # late delivery (measured)

    # ------------------------------------------------------------------ streams
    def _set_interval(self, link: int, msg_id: int, interval_us: float) -> int:
        if msg_id in UNENCODABLE:
            return int(M.MAV_RESULT_ACCEPTED)
        if interval_us == 0 and msg_id in PX4_DEFAULT_RATES_HZ and link in self.links:
            self.links[link].intervals[msg_id] = 1.0 / PX4_DEFAULT_RATES_HZ[msg_id]
            self.links[link].next_t[msg_id] = self.t
            return int(M.MAV_RESULT_ACCEPTED)
        if interval_us == 0 and msg_id not in PX4_DEFAULT_RATES_HZ:
            interval_us = -1   # 0 = default, and the default of this one is off
        return super()._set_interval(link, msg_id, interval_us)

    def _on_request_data_stream(self, link: int, msg: Any) -> list[Out]:
        return []   # ignored (measured)

    def message(self, msg_id: int) -> Any | None:
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and not self.gps_ok:
            return None   # not sent before the position is valid (measured)
        if msg_id == M.MAVLINK_MSG_ID_TIMESYNC:
            return M.MAVLink_timesync_message(0, int(self.t * 1e9))
        extra = self._px4_message(msg_id)
        return extra if extra is not None else super().message(msg_id)

    def _quat(self) -> list[float]:
        y = self.yaw / 2.0
        return [math.cos(y), 0.0, 0.0, math.sin(y)]

    def _px4_message(self, msg_id: int) -> Any | None:
        ms, us = self._boot_ms(), int(self.t_phys * 1e6)
        x, y, z = (float(v) for v in self.pos)
        vn, ve, vd = self._ned_vel()
        home = self.home if self.home is not None else np.array([x, y, 0.0])
        amsl = self.frame.alt_m + z
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message(ms, *self._quat(), 0.0, 0.0, self.yaw_rate, [0.0] * 4)
        if msg_id == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            return M.MAVLink_highres_imu_message(us, 0.0, 0.0, -9.81, 0.0, 0.0, self.yaw_rate, 0.2, 0.0, 0.4,
                                                 1013.0, 0.0, float(amsl), 20.0, 0x1FFF, 0)
        if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            nan9 = [float("nan")] + [0.0] * 20
            return M.MAVLink_odometry_message(us, 1, 8, float(y - home[1]), float(x - home[0]), float(-z),
                                              self._quat(), vn, ve, vd, 0.0, 0.0, self.yaw_rate, nan9, nan9, 0, 0, 100)
        if msg_id == M.MAVLINK_MSG_ID_ALTITUDE:
            return M.MAVLink_altitude_message(us, float(amsl), float(amsl), z, z, float("nan"), z)
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
            return M.MAVLink_distance_sensor_message(ms, 10, 4000, max(10, int(z * 100)), 0, 0, 25, 0)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return M.MAVLink_attitude_target_message(ms, 0, self._quat(), 0.0, 0.0, 0.0, 0.5 if self.armed else 0.0)
        if msg_id == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            tgt = self._nav_target_peek()
            tn, te, td = ((float(tgt[1] - home[1]), float(tgt[0] - home[0]), float(-tgt[2])) if tgt is not None
                          else (float("nan"),) * 3)
            return M.MAVLink_position_target_local_ned_message(ms, 1, 0, tn, te, td, 0, 0, 0, 0, 0, 0, 0, 0)
        if msg_id == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            pwm = 1500 if self.armed else 900
            return M.MAVLink_servo_output_raw_message(us & 0xFFFFFFFF, 0, *([pwm] * 4), *([0] * 12))
        if msg_id == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            return M.MAVLink_estimator_status_message(us, 0x3FF if self.ekf_ok else 0xA4, 0, 0, 0, 0, 0, 0, 0.5, 0.5)
        if msg_id == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return M.MAVLink_mission_current_message(0, 0, 0, 0)
        if msg_id == M.MAVLINK_MSG_ID_PING:
            self.ping_seq += 1
            return M.MAVLink_ping_message(us, self.ping_seq, 0, 0)
        if msg_id == M.MAVLINK_MSG_ID_SCALED_PRESSURE:
            return M.MAVLink_scaled_pressure_message(ms, 1001.0, 0.0, 2000, 0)
        if msg_id == M.MAVLINK_MSG_ID_VIBRATION:
            return M.MAVLink_vibration_message(us, 0.01, 0.01, 0.01, 0, 0, 0)
        return None

    def msg_sys_status(self) -> Any:
        present, enabled = (SENSORS_PRESENT, SENSORS_ENABLED) if self.ekf_ok else (0, 0)
        health = enabled | (PREARM_BIT if self.armable() and not self.armed else 0)
        return M.MAVLink_sys_status_message(present, enabled, health, 0, 16200, 0, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    # ------------------------------------------------------------------ parameters: bytewise INT32, types must match
    def _index(self, name: str) -> int:
        return sorted(self.params).index(name)

    def param_value(self, name: str, index: int = 65535) -> Any:
        value, ptype = self.params[name]
        wire = int32_as_float(value) if ptype == P_INT32 else value
        return M.MAVLink_param_value_message(param_id=name.encode(), param_value=wire, param_type=ptype,
                                             param_count=len(self.params), param_index=self._index(name))

    def _on_param_set(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        pid = (msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id).rstrip("\x00")
        if pid not in self.params or msg.param_type != self.params[pid][1]:
            return []   # unknown, or the type does not match: silently dropped (measured)
        ptype = self.params[pid][1]
        value = float(float_as_int32(msg.param_value)) if ptype == P_INT32 else float(msg.param_value)
        self.params[pid] = (value, ptype)
        return [(link, self.param_value(pid))]

    # ------------------------------------------------------------------ modes and arming
    def _set_mode(self, mode: int) -> list[Out]:
        if mode == self.mode:
            return []
        if mode == LAND:
            self.mode_before_land = self.mode
        self.mode = mode
        self.intended = mode
        self.failsafe_offboard = False
        self.hold = None
        self.land_xy = None
        self.target = None
        if mode != TAKEOFF:
            self.takeoff_alt = None
            self.already_higher = False
        return []   # no extra heartbeat (measured)

    def mode_change(self, mode: int) -> tuple[bool, list[Out]]:
        if mode not in MODE_NAMES:
            return False, []
        if self.armed and mode == OFFBOARD and not self._sp_fresh():
            return False, []   # refused, no text (the text only for compid 190)
        return True, self._set_mode(mode)

    def _arm(self, force: bool) -> tuple[int, list[Out]]:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED, []
        if not force and not self.armable():
            why = "Arming denied: Resolve system health failures first"
            return M.MAV_RESULT_TEMPORARILY_REJECTED, self._text(2, why)
        self.armed = True
        self.armed_t = self.landed_since = self.t
        self.touchdown_t = None
        self.land_detected = False
        out = self._text(6, "Armed by external command")
        if self.mode == TAKEOFF:
            out += self._start_takeoff()
        elif self.mode == OFFBOARD and self.sp is not None and self.sp[2] > 0.5:
            self.spool_until = self.t + self.cfg.timing.spool_s   # arming in OFFBOARD with a raised setpoint
            self.takeoff_detected_at = self.t + TAKEOFF_DETECT_S
        return M.MAV_RESULT_ACCEPTED, out

    def _start_takeoff(self) -> list[Out]:
        if self.takeoff_alt is None or self.takeoff_alt <= self.pos[2] + 0.5:
            self.already_higher = True
            return self._text(2, "Already higher than takeoff altitude")
        self.spool_until = self.t + self.cfg.timing.spool_s
        self.taking_off = True
        self.takeoff_detected_at = self.t + TAKEOFF_DETECT_S
        return []

    def _disarm(self) -> list[Out]:
        was = self.armed
        out = super()._disarm()
        self.failsafe_offboard = False
        return [o for o in out if o[1].get_type() != "STATUSTEXT"] if was else []

    def _auto_disarm(self, now: float) -> list[Out]:
        if self.touchdown_t is not None and self.land_detected:
            if now - self.touchdown_t >= LAND_DETECT_S + self.param("COM_DISARM_LAND"):
                out = self._disarm() + self._text(6, "Disarmed by landing")
                self._set_mode(self.mode_before_land)   # the mode before LAND comes back (measured)
                return out
            return []
        if self.touchdown_t is not None and self.mode == LAND:
            if now - self.touchdown_t >= LAND_DETECT_S:
                self.land_detected = True
                return self._text(6, "Landing detected")
            return []
        if self.mode == TAKEOFF and self.already_higher:
            return []   # not within 6 s measured in that state
        delay = self.param("COM_DISARM_PRFLT")
        if delay > 0 and now - self.landed_since >= delay + PRFLT_EXTRA_S:
            return self._disarm() + self._text(6, "Disarmed by auto preflight disarming")
        return []

    def _on_touchdown(self, speed_mps: float) -> list[Out]:
        return []

    # ------------------------------------------------------------------ commands
    def _on_command_long(self, link: int, msg: Any) -> list[Out]:
        if not self._addressed(msg):
            return []
        return super()._on_command_long(link, msg)

    def _on_command_int(self, link: int, msg: Any) -> list[Out]:
        if not self._addressed(msg):
            return []
        return super()._on_command_int(link, msg)

    def _addressed(self, msg: Any) -> bool:
        """Commands must name this system (component 0 or 1); to system 0 only the capabilities request."""
        if msg.target_system == 0:
            return bool(msg.command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
        return bool(msg.target_system == self.cfg.sysid and msg.target_component in (0, self.cfg.compid))

    def _command(self, link: int, msg: Any, cmd: int, p: tuple[float, ...], frame: int | None) -> list[Out]:
        R = M
        if cmd == R.MAV_CMD_DO_SET_MODE:
            self.counters["commands"] += 1
            result, out = self._do_set_mode(p)
            return self._ack(link, msg, cmd, result) + out
        if cmd == R.MAV_CMD_NAV_TAKEOFF:
            self.counters["commands"] += 1
            alt = p[6]
            self._set_mode(TAKEOFF)
            self.takeoff_alt = (self.param("MIS_TAKEOFF_ALT") if not math.isfinite(alt)
                                else float(alt) - self.frame.alt_m)   # p7 is AMSL (measured)
            out = self._start_takeoff() if self.armed else []
            return self._ack(link, msg, cmd, R.MAV_RESULT_ACCEPTED) + out
        if cmd == R.MAV_CMD_NAV_LAND:
            self.counters["commands"] += 1
            self._set_mode(LAND)
            return self._ack(link, msg, cmd, R.MAV_RESULT_ACCEPTED) + self._text(6, "Landing at current position")
        if cmd == R.MAV_CMD_REQUEST_MESSAGE and int(p[0]) in UNENCODABLE:
            self.counters["commands"] += 1
            return self._ack(link, msg, cmd, R.MAV_RESULT_ACCEPTED)
        if cmd == R.MAV_CMD_GET_MESSAGE_INTERVAL:
            self.counters["commands"] += 1
            mid = int(p[0])
            ls = self.links.get(link)
            iv = ls.intervals.get(mid) if ls is not None else None
            reply = M.MAVLink_message_interval_message(mid, -1 if iv is None else int(round(iv * 1e6)))
            return self._ack(link, msg, cmd, R.MAV_RESULT_ACCEPTED) + [(link, reply)]
        if cmd in (R.MAV_CMD_DO_SEND_BANNER, R.MAV_CMD_DO_CHANGE_SPEED, R.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            self.counters["commands"] += 1
            return self._ack(link, msg, cmd, R.MAV_RESULT_UNSUPPORTED)
        return super()._command(link, msg, cmd, p, frame)

    def _do_set_mode(self, p: tuple[float, ...]) -> tuple[int, list[Out]]:
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_ACCEPTED, []    # accepted, nothing changes (measured)
        main, sub = int(p[1]), int(p[2])
        if main == MAIN_AUTO:
            mode = px4_mode(MAIN_AUTO, SUB_MISSION if sub == 0 else sub)   # ArduCopter's (1, 4): MISSION
            if mode not in MODE_NAMES:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, self._text(2, "Unsupported auto mode")
        elif main in (MAIN_OFFBOARD, MAIN_POSCTL):
            mode = px4_mode(main)
        else:
            return M.MAV_RESULT_ACCEPTED, []    # an unknown (or not simulated) main mode: nothing changes
        ok, out = self.mode_change(mode)
        return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_TEMPORARILY_REJECTED), out

    def _on_set_mode(self, link: int, msg: Any) -> list[Out]:
        if msg.target_system not in (0, self.cfg.sysid):
            return []
        cm = int(msg.custom_mode)   # works to system 0 too, is ACKed, and decodes like DO_SET_MODE (measured)
        result, out = self._do_set_mode((float(msg.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)))
        ack = M.MAVLink_command_ack_message(command=M.MAV_CMD_DO_SET_MODE, result=result, progress=0,
                                            result_param2=0, target_system=msg.get_srcSystem(),
                                            target_component=msg.get_srcComponent())
        return [(link, ack)] + out

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> tuple[int, list[Out]]:
        if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return M.MAV_RESULT_UNSUPPORTED, []   # measured
        if not self.armed or self.landed:
            return M.MAV_RESULT_FAILED, []
        lat, lon = (p[4], p[5]) if frame is None else (p[4] * 1e-7, p[5] * 1e-7)
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return M.MAV_RESULT_DENIED, []
        x, y, _ = self.frame.wgs84_to_aoi(lat, lon)
        z = float(p[6]) - self.frame.alt_m if math.isfinite(p[6]) else float(self.pos[2])   # AMSL, any frame
        self._set_mode(HOLD)
        self.hold = self._fenced(np.array([x, y, z]))
        return M.MAV_RESULT_ACCEPTED, []

    # ------------------------------------------------------------------ OFFBOARD setpoints
    def _setpoint(self, tgt: np.ndarray) -> list[Out]:
        self.sp = self._fenced(tgt)
        self.sp_t = self.t
        self.counters["targets"] += 1
        if self.failsafe_offboard and self.armed:   # back to OFFBOARD by itself (measured)
            self.failsafe_offboard = False
            self.mode = OFFBOARD
            self.hold = None
        return []

    def _on_set_position_target_global_int(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg):
            return []
        use_pos, _ = self._type_mask_position(msg.type_mask)
        if not use_pos:
            return []
        x, y, _ = self.frame.wgs84_to_aoi(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
        rel = msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        z = float(msg.alt) if rel else float(msg.alt) - self.frame.alt_m
        return self._setpoint(np.array([float(x), float(y), z]))

    def _on_set_position_target_local_ned(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return []
        use_pos, _ = self._type_mask_position(msg.type_mask)
        if not use_pos:
            return []
        home = self.home if self.home is not None else np.array([self.pos[0], self.pos[1], 0.0])
        return self._setpoint(np.array([home[0] + msg.y, home[1] + msg.x, -msg.z]))

    # ------------------------------------------------------------------ flight
    def _landing(self) -> bool:
        return self.mode == LAND

    def landed_state(self) -> int:
        if self.landed and self.spool_until is None:
            return 1
        if self.spool_until is not None or self.mode == TAKEOFF:
            return 3
        return 4 if self.mode == LAND else 2

    def _fence_enabled(self) -> bool:
        return self.cfg.fence is not None   # the AOI as a geofence (not a measured PX4 behaviour)

    def _fenced(self, p: np.ndarray) -> np.ndarray:
        f = self.cfg.fence
        if f is None:
            return p
        q = np.array(p, dtype=float)
        q[0] = min(max(q[0], f[0] + 2.0), f[2] - 2.0)
        q[1] = min(max(q[1], f[1] + 2.0), f[3] - 2.0)
        return q

    def _limits(self, target: np.ndarray | None) -> CopterLimits:
        v = self.param("MPC_XY_CRUISE") if self.mode != OFFBOARD else self.param("MPC_XY_VEL_MAX")
        climb = self.param("MPC_TKO_SPEED") if self.mode == TAKEOFF else self.param("MPC_Z_VEL_MAX_UP")
        if target is not None and target[2] < self.pos[2]:
            climb = self.param("MPC_Z_VEL_MAX_DN")
            if self.mode == LAND:
                climb = 1.3 if self.pos[2] > 8.0 else self.param("MPC_LAND_SPEED")
            elif self.mode == POSCTL:
                climb = POSCTL_SINK_MPS
        return CopterLimits(v_max_mps=max(v, 0.01), climb_rate_mps=max(climb, 0.01),
                            accel_max_mps2=max(self.param("MPC_ACC_HOR"), 0.01), accel_z_mps2=2.0)

    def _stopping_point(self) -> np.ndarray:
        v = self.copter.vel
        a = max(self.param("MPC_ACC_HOR"), 0.01)
        p = self.pos + v * (np.linalg.norm(v[:2]) / (2.0 * a))
        p[2] = self.pos[2]
        return self._fenced(p)

    def _nav_target_peek(self) -> np.ndarray | None:
        if self.mode == OFFBOARD:
            return self.sp
        return self.hold

    def _nav_target(self) -> np.ndarray | None:
        if not self.armed or self.spool_until is not None:
            return None
        if self.landed and not (self.mode == OFFBOARD and self.sp is not None and self.sp[2] > 0.5):
            return None
        p = self.pos
        if self.mode == OFFBOARD:
            return self.sp
        if self.mode == TAKEOFF and self.takeoff_alt is not None:
            if self.hold is None:
                self.hold = np.array([p[0], p[1], self.takeoff_alt])
            return self.hold
        if self.mode == LAND:
            if self.land_xy is None:
                self.land_xy = self._stopping_point()[:2]
            return np.array([self.land_xy[0], self.land_xy[1], -1.0])
        if self.mode == POSCTL:
            if self.hold is None:
                self.hold = self._stopping_point()
            return np.array([self.hold[0], self.hold[1], -1.0])   # no sticks: it holds x/y and sinks
        if self.hold is None:
            self.hold = self._stopping_point()
        return self.hold

    def _step(self, dt: float) -> list[Out]:
        was_landed = self.landed
        out = super()._step(dt)
        if was_landed and not self.landed:
            self.landed_since = self.t_phys
        if self.takeoff_detected_at is not None and self.t_phys >= self.takeoff_detected_at:
            self.takeoff_detected_at = None
            out += self._text(6, "Takeoff detected")
        if self.mode == TAKEOFF and self.takeoff_alt is not None and not self.landed \
                and self.pos[2] >= self.takeoff_alt - 0.1:
            self._set_mode(HOLD)   # COM_TAKEOFF_ACT 0: Hold at the takeoff altitude
        if (self.mode == OFFBOARD and self.armed and not self.failsafe_offboard
                and self.t_phys - self.sp_t > self.param("COM_OF_LOSS_T")):
            # setpoints lost: "Failsafe activated" and POSCTL (COM_OBL_RC_ACT 0) or Hold (5), intended OFFBOARD
            fallback = HOLD if int(self.param("COM_OBL_RC_ACT")) == 5 else POSCTL
            self.mode = fallback
            self.hold = None
            self.failsafe_offboard = True
            out += self._text(2, "Failsafe activated")
        return out

    def _failsafe(self, t: float) -> list[Out]:
        return []   # NAV_DLL_ACT 0: no GCS-loss action
