"""The ArduRover personality: a skid-steered ArduPilot Rover on the same MAVLink services.

What differs from the simulated ArduCopter, each as measured on ArduRover SITL 4.7.0-dev
(rover-skid; ``tests/data/ardurover``):

* HEARTBEAT type 10 (GROUND_ROVER), autopilot 3; custom_mode INITIALISING 16 during boot,
  then MANUAL 0; HOLD 4, RTL 11, GUIDED 15 (mode 2 does not exist: "No such mode 2");
  base_mode 65 / 1 / 9 disarmed and 193 / 129 / 137 armed (MANUAL / HOLD / GUIDED, RTL 9);
  system_status 2 while initialising, 3 in HOLD, 4 in every other mode even disarmed.
* Telemetry streams at 1 Hz **unasked** on every link (MAV1_* = 1); SET_MESSAGE_INTERVAL
  changes a rate. NAV_CONTROLLER_OUTPUT only in GUIDED and RTL, POSITION_TARGET_GLOBAL_INT
  only once a position target exists (type_mask 0xFDF8, frame 0).
* No takeoff: NAV_TAKEOFF is always 3 UNSUPPORTED. No auto-disarm on the ground.
* Arming: "Throttle armed" / "Throttle disarmed"; "Arm: Gyros inconsistent" early in every
  mode, "Arm: AHRS: not using configured AHRS type" in GUIDED and RTL until the EKF uses GPS,
  "Arm: Mode not armable" in RTL. Armed, GUIDED before the EKF uses GPS: "Flight mode change
  failed".
* Position targets only in GUIDED, and **only with an acceleration-ignore bit** (type_mask bit
  6 or 7): otherwise dropped with the INFO text "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set
  ACC_IGNORE in mask", sent in two STATUSTEXT chunks. Every target is a stop point (see
  :mod:`sim.rover`); MISSION_ITEM_REACHED (seq 0) comes only for a target it stopped at,
  within WP_RADIUS. Velocity targets: clipped to WP_SPEED, "target not received last 3secs,
  stopping" 3 s after the last one.
* DO_CHANGE_SPEED (param 2) only in GUIDED (4 FAILED in HOLD); it holds across targets but is
  **lost when GUIDED is entered again**. DO_REPOSITION needs param 2 bit 0 outside GUIDED
  (else 2 DENIED) and switches to GUIDED.

Not simulated: the ASCII bytes at boot, the doubled heartbeats while initialising, home
following the disarmed rover, the EKF failsafe (status 5), steering modes other than these.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.autopilots import ROVER_GUIDED, ROVER_HOLD, ROVER_INITIALISING, ROVER_MANUAL, ROVER_MODES, ROVER_RTL
from sim.autopilot import SimAutopilot
from sim.autopilot.config import AutopilotConfig, AutopilotError
from sim.autopilot.params import P_INT8, P_INT16, P_INT32, P_REAL32
from sim.autopilot.telemetry import STREAMABLE
from sim.autopilot.vehicle import SEVERITY_CRITICAL, SEVERITY_INFO, SEVERITY_WARNING, Out, text
from sim.rover import SkidRover

#: ArduRover 4.7's modes (custom_mode; 2 is not one: "No such mode 2", measured), shared with the bridge
MANUAL, HOLD, RTL, GUIDED, INITIALISING = ROVER_MANUAL, ROVER_HOLD, ROVER_RTL, ROVER_GUIDED, ROVER_INITIALISING
LOITER, AUTO, SMART_RTL = 5, 10, 12
SIM_MODES = frozenset({MANUAL, HOLD, RTL, GUIDED})
POSITION_MODES = frozenset({LOITER, 6, 9, AUTO, RTL, SMART_RTL, GUIDED})
#: HEARTBEAT base_mode (disarmed; armed adds 0x80), measured
BASE_MODE = {INITIALISING: 65, MANUAL: 65, HOLD: 1, GUIDED: 9, RTL: 9}
ACC_IGNORE_BITS = 0x40 | 0x80        # bit 6 or 7 must be set (measured: bit 8 alone is not enough)
VELOCITY_TIMEOUT_S = 3.0             # hard-coded in this build (no GUID_TIMEOUT), measured 3.03-3.04 s
BOOT_READY_S = 2.4                   # INITIALISING -> MANUAL, measured ~2.4 s after start (scaled with the boot)

ROVER_STREAMS_1HZ = (  # streamed unasked on every link (what is simulated of the 24 measured)
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
)


def rover_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
    """The measured ArduRover (rover-skid) parameters; WP_SPEED from the scenario's UGV when given."""
    lim = cfg.rover
    p: dict[str, tuple[float, int]] = {
        "ARMING_CHECK": (1.0, P_INT32), "CRUISE_SPEED": (lim.cruise_mps, P_REAL32),
        "CRUISE_THROTTLE": (75.0, P_INT8), "FENCE_ENABLE": (1.0 if cfg.fence is not None else 0.0, P_INT8),
        "FENCE_MARGIN": (2.0, P_REAL32), "FS_ACTION": (2.0, P_INT8), "FS_CRASH_CHECK": (0.0, P_INT8),
        "FS_EKF_ACTION": (1.0, P_INT8), "FS_GCS_ENABLE": (0.0, P_INT8), "FS_GCS_TIMEOUT": (5.0, P_REAL32),
        "FS_THR_ENABLE": (1.0, P_INT8), "FS_TIMEOUT": (1.5, P_REAL32), "GUID_OPTIONS": (0.0, P_INT32),
        "INITIAL_MODE": (0.0, P_INT8), "LOIT_RADIUS": (2.0, P_REAL32), "MAV_GCS_SYSID": (255.0, P_INT16),
        "MAV_SYSID": (float(cfg.sysid), P_INT16), "MAV1_EXTRA1": (1.0, P_INT16), "MAV1_EXT_STAT": (1.0, P_INT16),
        "MAV1_PARAMS": (10.0, P_INT16), "MAV1_POSITION": (1.0, P_INT16), "RTL_SPEED": (0.0, P_REAL32),
        "SIM_SPEEDUP": (float(cfg.speedup), P_REAL32), "STAT_RUNTIME": (0.0, P_INT32),
        "WP_ACCEL": (0.0, P_REAL32), "WP_PIVOT_ANGLE": (round(math.degrees(lim.pivot_angle_rad), 6), P_INT16),
        "WP_PIVOT_RATE": (round(math.degrees(lim.pivot_rate_radps), 6), P_INT16), "WP_RADIUS": (3.0, P_REAL32),
        "WP_SPEED": (lim.cruise_mps, P_REAL32),
    }
    for name, value in cfg.params:
        if name not in p:
            raise AutopilotError(f"--param {name}: unknown ArduRover parameter (known: {', '.join(sorted(p))})",
                                 "--param", name)
        p[name] = (float(value), p[name][1])
    return p


def chunked_texts(severity: int, message: str, text_id: int) -> list[Any]:
    """A STATUSTEXT over 50 characters as ArduPilot sends it: 50-character chunks sharing ``id``."""
    raw = message.encode()
    parts = [raw[i:i + 50] for i in range(0, len(raw), 50)] or [b""]
    return [mavlink.MAVLink_statustext_message(severity=severity, text=part, id=text_id if len(parts) > 1 else 0,
                                               chunk_seq=k) for k, part in enumerate(parts)]


class RoverAutopilot(SimAutopilot):
    """The simulated ArduRover: :class:`SimAutopilot`'s services with the rover's rules and :class:`SkidRover`."""

    GUIDED_MODE = GUIDED
    MAV_TYPE = mavlink.MAV_TYPE_GROUND_ROVER
    CAPABILITIES = 0xF1EF & ~0x20   # measured 0xF1EF; FTP (0x20) not simulated
    BANNER = ("ArduRover V4.7.0-dev (mttsim01)", "sim.autopilot skid rover")
    STREAMABLE = frozenset(STREAMABLE | set(ROVER_STREAMS_1HZ))

    def __init__(self, cfg: AutopilotConfig) -> None:
        super().__init__(cfg)
        self.copter = SkidRover(limits=cfg.rover, pos=np.array([cfg.start_x_m, cfg.start_y_m, 0.0]),  # type: ignore[assignment]
                                yaw_rad=cfg.start_yaw_rad % (2 * math.pi), footprint_m=cfg.footprint_m,
                                obstacles=[np.asarray(o) for o in cfg.obstacles])
        self.rover: SkidRover = self.copter  # type: ignore[assignment]
        self.mode = INITIALISING
        self.yaw = self.rover.yaw_rad
        self.reached_sent = True
        self.driven = False
        self.vel_warned = True
        self.text_id = 0
        self.last_target: np.ndarray | None = None

    @staticmethod
    def default_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
        return rover_params(cfg)

    # ------------------------------------------------------------------ identity
    def base_mode(self) -> int:
        return BASE_MODE.get(self.mode, 1) | (0x80 if self.armed else 0)

    def system_status(self) -> int:
        if self.mode == INITIALISING:
            return 2  # MAV_STATE_CALIBRATING
        return 3 if self.mode == HOLD else 4  # STANDBY in HOLD, ACTIVE otherwise (measured)

    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(type=self.MAV_TYPE, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 base_mode=self.base_mode(), custom_mode=self.mode,
                                                 system_status=self.system_status(), mavlink_version=3)

    def landed_state(self) -> int:
        return 1  # MAV_LANDED_STATE_ON_GROUND, always

    def add_link(self, link: int) -> None:
        super().add_link(link)
        ls = self.links[link]
        for mid in ROVER_STREAMS_1HZ:  # MAV1_* = 1: 1 Hz unasked (measured)
            ls.intervals[mid] = 1.0
            ls.next_t[mid] = self.t + 1.0

    def _boot_events(self) -> list[tuple[float, str]]:
        ev = [e for e in super()._boot_events() if e[1] != "ready"]
        ready_s = min(BOOT_READY_S, self.cfg.timing.ahrs_s * BOOT_READY_S / 4.45)
        return sorted([(ready_s, "ready"), *ev], key=lambda e: e[0])

    def _boot_event(self, name: str) -> list[Out]:
        out = super()._boot_event(name)
        if name == "ready" and self.mode == INITIALISING:
            self.mode = MANUAL  # INITIAL_MODE 0
        return out

    # ------------------------------------------------------------------ messages
    def message(self, msg_id: int) -> Any | None:
        M = mavlink
        if msg_id == M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT:
            if self.mode not in (GUIDED, RTL):
                return None
            tgt = self._drive_target()
            dist = 0 if tgt is None else int(min(math.hypot(tgt[0] - self.pos[0], tgt[1] - self.pos[1]), 65535))
            brg = 0 if tgt is None else int(round(math.degrees(math.atan2(tgt[0] - self.pos[0],
                                                                          tgt[1] - self.pos[1]))))
            return M.MAVLink_nav_controller_output_message(0.0, 0.0, int(round(math.degrees(self.yaw))), brg, dist,
                                                           0.0, 0.0, 0.0)
        if msg_id == M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT:
            if self.last_target is None or self.mode not in (GUIDED, RTL):
                return None
            lat, lon = self._latlon(self.last_target[0], self.last_target[1])
            return M.MAVLink_position_target_global_int_message(self._boot_ms(), 0, 0xFDF8, lat, lon, 0.0,
                                                                0, 0, 0, 0, 0, 0, 0, 0)
        return super().message(msg_id)

    # ------------------------------------------------------------------ modes and arming
    def mode_change(self, mode: int) -> tuple[bool, list[Out]]:
        if mode not in ROVER_MODES or mode == INITIALISING:
            return False, [(None, text(SEVERITY_WARNING, f"No such mode {mode}"))]
        if mode not in SIM_MODES or (self.armed and mode in POSITION_MODES and not self.ekf_ok):
            return False, [(None, text(SEVERITY_WARNING, "Flight mode change failed"))]
        return True, self._set_mode(mode)

    def _set_mode(self, mode: int) -> list[Out]:
        if mode == self.mode:
            return []
        self.mode = mode
        self.vel_cmd = None
        self.target = None
        self.hold = None
        self.last_target = None if mode != RTL else self.home
        if mode == GUIDED:
            self.speed_override = None  # DO_CHANGE_SPEED is lost when GUIDED is entered again (measured)
        return [(None, self.heartbeat())]  # one extra heartbeat at once (measured)

    def prearm_failures(self) -> list[str]:
        tm = self.cfg.timing
        fails = []
        if self.t < tm.gyro_s:
            fails.append("Arm: Gyros inconsistent")
        elif self.mode in POSITION_MODES and not self.ekf_ok:
            fails.append("Arm: AHRS: not using configured AHRS type")
        if not fails and self.mode not in (MANUAL, HOLD, GUIDED):
            fails.append("Arm: Mode not armable")
        return fails

    def _arm(self, force: bool) -> tuple[int, list[Out]]:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        fails = [] if force else self.prearm_failures()
        if fails:
            return mavlink.MAV_RESULT_FAILED, [(None, text(SEVERITY_CRITICAL, f)) for f in fails]
        self.armed = True
        self.armed_t = self.t
        out: list[Out] = [(None, text(SEVERITY_INFO, "Throttle armed"))]
        o = self.msg_origin()
        if o is not None and self.mode == GUIDED:
            out.insert(0, (None, o))  # GPS_GLOBAL_ORIGIN unasked at arming in GUIDED (measured)
        return mavlink.MAV_RESULT_ACCEPTED, out

    def _disarm(self) -> list[Out]:
        if not self.armed:
            return []
        self.armed = False
        self.target = None
        self.vel_cmd = None
        self.rover.speed_mps = 0.0
        return [(None, text(SEVERITY_INFO, "Throttle disarmed"))]

    # ------------------------------------------------------------------ commands and targets
    def _command(self, link: int, msg: Any, cmd: int, p: tuple[float, ...], frame: int | None) -> list[Out]:
        M = mavlink
        if cmd in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND):
            self.counters["commands"] += 1
            return self._ack(link, msg, cmd, M.MAV_RESULT_UNSUPPORTED)  # no takeoff on a rover (measured)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.counters["commands"] += 1
            ok, msgs = self.mode_change(RTL) if self.home is not None else (False, [])
            return self._ack(link, msg, cmd, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED) + msgs
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            self.counters["commands"] += 1
            ok = self.mode == GUIDED and p[1] > 0
            if ok:
                self.speed_override = float(p[1])
            return self._ack(link, msg, cmd, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED)
        return super()._command(link, msg, cmd, p, frame)

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> tuple[int, list[Out]]:
        M = mavlink
        out: list[Out] = []
        if self.mode != GUIDED:
            if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_DENIED, out   # measured
            ok, msgs = self.mode_change(GUIDED)
            out += msgs
            if not ok:
                return M.MAV_RESULT_FAILED, out
        lat, lon = (p[4], p[5]) if frame is None else (p[4] * 1e-7, p[5] * 1e-7)
        if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
            return M.MAV_RESULT_DENIED, out
        x, y, _ = self.frame.wgs84_to_aoi(lat, lon)
        out += self._set_target(np.array([x, y, 0.0]))
        return M.MAV_RESULT_ACCEPTED, out

    def _acc_masked(self, msg: Any) -> list[Out] | None:
        """None if the target may be used; else the chunked text that says why it is dropped (measured)."""
        if msg.type_mask & ACC_IGNORE_BITS:
            return None
        self.text_id = self.text_id % 255 + 1
        why = f"Ignoring {msg.get_type()}; set ACC_IGNORE in mask"
        return [(None, m) for m in chunked_texts(SEVERITY_INFO, why, self.text_id)]

    def _on_set_position_target_global_int(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or self.mode != GUIDED:
            return []  # silently ignored outside GUIDED (measured)
        drop = self._acc_masked(msg)
        return drop if drop is not None else super()._on_set_position_target_global_int(link, msg)

    def _on_set_position_target_local_ned(self, link: int, msg: Any) -> list[Out]:
        if not self._for_us(msg) or self.mode != GUIDED:
            return []
        drop = self._acc_masked(msg)
        return drop if drop is not None else super()._on_set_position_target_local_ned(link, msg)

    def _set_target(self, target: np.ndarray) -> list[Out]:
        out = super()._set_target(np.array([target[0], target[1], 0.0]))
        self.last_target = self.target
        self.reached_sent = False
        self.driven = False   # MISSION_ITEM_REACHED only after driving to it (none for a target where it stands)
        return out

    def _set_velocity(self, v: np.ndarray) -> None:
        super()._set_velocity(v)
        self.vel_warned = False

    # ------------------------------------------------------------------ driving
    def _cruise(self) -> float:
        v = self.param("WP_SPEED") if self.speed_override is None else self.speed_override
        return max(0.05, min(v, self.cfg.rover.top_mps))

    def _drive_target(self) -> np.ndarray | None:
        if self.mode == RTL:
            return self.home
        if self.mode == GUIDED:
            return self.target
        return None

    def _step(self, dt: float) -> list[Out]:
        out: list[Out] = []
        r = self.rover
        v_old = r.vel
        if not self.armed:
            r.step(dt)
        elif self.mode == GUIDED and self.vel_cmd is not None:
            if self.t_phys - self.vel_cmd_t <= VELOCITY_TIMEOUT_S:
                v = self.vel_cmd[:2]
                n = float(np.hypot(v[0], v[1]))
                cap = self.param("WP_SPEED")   # clipped to WP_SPEED, even with DO_CHANGE_SPEED (measured)
                r.step(dt, velocity=v * (min(n, cap) / n) if n > cap else v)
            else:
                self.vel_cmd = None
                if not self.vel_warned:
                    self.vel_warned = True
                    out.append((None, text(SEVERITY_WARNING, "target not received last 3secs, stopping")))
                r.step(dt)
        else:
            tgt = self._drive_target() if self.mode in (GUIDED, RTL) else None
            rtl_speed = self.param("RTL_SPEED")
            speed = rtl_speed if self.mode == RTL and rtl_speed > 0 else self._cruise()
            r.step(dt, target=None if tgt is None else tgt[:2], speed_mps=speed)
            self.driven = self.driven or r.speed_mps > 0.2
            if (tgt is not None and self.mode == GUIDED and not self.reached_sent and self.driven
                    and r.speed_mps < 0.05
                    and math.hypot(tgt[0] - r.pos[0], tgt[1] - r.pos[1]) <= self.param("WP_RADIUS")):
                self.reached_sent = True   # only for a target it stopped at (measured)
                out.append((None, mavlink.MAVLink_mission_item_reached_message(0)))
        self.yaw = r.yaw_rad
        self.yaw_rate = r.yaw_rate_radps
        self.accel = (r.vel - v_old) / dt
        return out
