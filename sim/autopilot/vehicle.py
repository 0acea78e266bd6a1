"""The vehicle: modes, arming, failsafes, boot timeline, heartbeat and the point-mass physics."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.ardupilot import COPTER_MODES, GUIDED, LAND, LOITER, RTL, STABILIZE, mode_name, requires_position
from sim.autopilot.config import AutopilotConfig
from sim.autopilot.params import P_INT32, default_params
from sim.copter import CopterLimits, PointMassCopter

#: the ArduCopter modes (protocol.ardupilot.COPTER_MODES) this vehicle simulates
SIM_MODES = frozenset({STABILIZE, GUIDED, LOITER, RTL, LAND})
POS_CONTROL_MODES = (GUIDED, LOITER, LAND)

BASE_DISARMED = 81   # CUSTOM_MODE_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED (measured)
FLAG_GUIDED = 8      # follows the position controller (measured)
FLAG_ARMED = 128

MAV_STATE_BOOT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 1, 3, 4, 5
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4

SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_INFO = 2, 4, 6

GRAVITY_MPS2 = 9.80665
YAW_SLEW_RADPS = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s
LAND_DETECT_S = 3.0                  # touchdown -> disarm (measured 2.9 s)
FORCE_ARM_MAGIC = (2989.0, 21196.0)
#: ArduCopter's ``allows_arming()``, restricted to the simulated modes (RTL and LAND: "Mode not armable")
ARMABLE_MODES = (STABILIZE, GUIDED, LOITER)

Out = tuple[int | None, Any]  # (link id, or None for every link; a pymavlink message)


@dataclass
class _LinkState:
    intervals: dict[int, float] = field(default_factory=dict)  # msg id -> sim seconds
    next_t: dict[int, float] = field(default_factory=dict)
    upload: dict[str, Any] | None = None                        # mission upload in progress


def text(severity: int, text: str) -> Any:
    return mavlink.MAVLink_statustext_message(severity=severity, text=text.encode()[:50], id=0, chunk_seq=0)


class Vehicle:
    """The simulated ArduCopter's state and rules, without the MAVLink services around it.

    Time ``t`` is the boot clock in simulated seconds. :meth:`handle` takes one decoded
    message from link ``link``; :meth:`advance` runs physics and timers up to ``t``. Both
    return ``(link, message)`` pairs (link None: every link). The services
    (:mod:`~sim.autopilot.telemetry`, :mod:`~sim.autopilot.commands`,
    :mod:`~sim.autopilot.params`, :mod:`~sim.autopilot.mission`) add their ``_on_<MESSAGE>``
    handlers; :class:`sim.autopilot.SimAutopilot` composes them.
    """

    #: the mode in which position targets are flown (ArduCopter GUIDED 4; each personality its own)
    GUIDED_MODE: int = GUIDED

    def __init__(self, cfg: AutopilotConfig) -> None:
        self.cfg = cfg
        self.frame = cfg.frame
        self.params = self.default_params(cfg)
        self.links: dict[int, _LinkState] = {}
        self.t = 0.0
        self.t_phys = 0.0
        self.copter = PointMassCopter(limits=cfg.limits, pos=np.array([cfg.start_x_m, cfg.start_y_m, 0.0]))
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.accel = np.zeros(3)
        self.mode = STABILIZE
        self.armed = False
        self.armed_t = 0.0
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

    @staticmethod
    def default_params(cfg: AutopilotConfig) -> dict[str, tuple[float, int]]:
        """This personality's parameters (name -> (value, MAV_PARAM_TYPE)), with ``cfg.params`` applied."""
        return default_params(cfg)

    def param(self, name: str) -> float:
        return self.params[name][0]

    def add_link(self, link: int) -> None:
        self.links[link] = _LinkState()

    def remove_link(self, link: int) -> None:
        self.links.pop(link, None)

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

    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(type=mavlink.MAV_TYPE_QUADROTOR,
                                                 autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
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

    def msg_origin(self) -> Any | None:
        if self.home is None:
            return None
        lat, lon = self._latlon(self.home[0], self.home[1])
        return mavlink.MAVLink_gps_global_origin_message(lat, lon, int(round(self.frame.alt_m * 1000)),
                                                         int(self.t * 1e6))

    def param_value(self, name: str, index: int = 65535) -> Any:
        value, ptype = self.params[name]
        return mavlink.MAVLink_param_value_message(param_id=name.encode(), param_value=value, param_type=ptype,
                                                   param_count=len(self.params), param_index=index)

    def _boot_events(self) -> list[tuple[float, str]]:
        tm = self.cfg.timing
        ev = [(0.0, "ready"), (tm.ahrs_s, "ekf_init"), (tm.attitude_s, "attitude"), (tm.gps_s, "gps"),
              (tm.home_s, "home"), (tm.ekf_s, "ekf")]
        return sorted(ev, key=lambda e: e[0])

    def _boot_event(self, name: str) -> list[Out]:
        out: list[Out] = []
        if name == "ready":
            out += [(None, text(SEVERITY_INFO, "ArduPilot Ready")), (None, text(SEVERITY_INFO, "AHRS: DCM active"))]
        elif name == "ekf_init":
            out += [(None, text(SEVERITY_INFO, "EKF3 IMU0 initialised")),
                    (None, text(SEVERITY_INFO, "AHRS: EKF3 active"))]
        elif name == "attitude":
            out.append((None, text(SEVERITY_INFO, "EKF3 IMU0 tilt alignment complete")))
        elif name == "gps":
            out.append((None, text(SEVERITY_INFO, "GPS 1: detected u-blox")))
        elif name == "home":
            self.home = np.array([self.pos[0], self.pos[1], 0.0])
            out.append((None, self.msg_origin()))
            out.append((None, text(SEVERITY_INFO, "EKF3 IMU0 origin set")))
            out.append((None, text(SEVERITY_INFO, f"Field Elevation Set: {round(self.frame.alt_m):.0f}m")))
        elif name == "ekf":
            out.append((None, text(SEVERITY_INFO, "EKF3 IMU0 is using GPS")))
        return out

    def next_due(self) -> float:
        """Boot-clock time of the next output due (heartbeat, timers; streams: telemetry)."""
        t = [self.next_hb, self.t + 0.1]
        if self.boot_events:
            t.append(self.boot_events[0][0])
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
        return out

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
                            accel_max_mps2=max(self.param("WPNAV_ACCEL") / 100.0, 0.01),
                            accel_z_mps2=max(self.param("WPNAV_ACCEL_Z") / 100.0, 0.01))

    def _landing(self) -> bool:
        return self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land")

    def _stopping_point(self) -> np.ndarray:
        v = self.copter.vel
        a = max(self.param("WPNAV_ACCEL") / 100.0, 0.01)
        p = self.pos + v * (np.linalg.norm(v[:2]) / (2.0 * a))
        p[2] = self.pos[2] + v[2] * abs(v[2]) / (2.0 * a)
        return self._fenced(p)

    def _fence_enabled(self) -> bool:
        return self.cfg.fence is not None and self.param("FENCE_ENABLE") >= 0.5

    def _fenced(self, p: np.ndarray) -> np.ndarray:
        f = self.cfg.fence
        if f is None or not self._fence_enabled():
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
                out += self._on_touchdown(speed)
        if self.copter.pos[2] < 0.0:
            self.copter.pos[2] = 0.0
            self.copter.vel[2] = max(0.0, self.copter.vel[2])
        # fence: never leave the AOI square (stop at the fence)
        f = self.cfg.fence
        if f is not None and self._fence_enabled():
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
        if self.armed and self.landed and self.spool_until is None:
            out += self._auto_disarm(now)
        return out

    def _on_touchdown(self, speed_mps: float) -> list[Out]:
        return [(None, text(SEVERITY_INFO, f"SIM Hit ground at {speed_mps:.6f} m/s"))]

    def _auto_disarm(self, now: float) -> list[Out]:
        """Armed on the ground: disarm after a landing, or after DISARM_DELAY without taking off."""
        if self.touchdown_t is not None and self._landing() and now - self.touchdown_t >= LAND_DETECT_S:
            return self._disarm()
        if self.param("DISARM_DELAY") > 0 and now - self.landed_since >= self.param("DISARM_DELAY"):
            return self._disarm()
        return []

    def _failsafe(self, t: float) -> list[Out]:
        enable = int(self.param("FS_GCS_ENABLE"))
        if self.failsafe_gcs or enable == 0 or self.gcs_last_t is None or not self.armed:
            return []
        if t - self.gcs_last_t <= self.param("FS_GCS_TIMEOUT"):
            return []
        self.failsafe_gcs = True
        out: list[Out] = [(None, text(SEVERITY_CRITICAL, "GCS Failsafe"))]
        if self.landed:
            return out + self._disarm()
        return out + self._set_mode(LAND if enable == 5 else RTL)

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
        """Try to switch mode; (accepted, messages).

        ArduCopter's rule (measured): while disarmed every mode is accepted; while armed, a
        mode that needs a position (:func:`protocol.ardupilot.requires_position`) is refused
        until the EKF uses GPS, with "Mode change to GUIDED failed: requires position"
        (severity 4; DO_SET_MODE result FAILED).
        """
        if mode not in COPTER_MODES:
            return False, [(None, text(SEVERITY_WARNING, f"No such mode {mode}"))]
        if mode not in SIM_MODES:
            why = f"Mode change to {COPTER_MODES[mode]} failed: not simulated"
            return False, [(None, text(SEVERITY_WARNING, why))]
        if self.armed and requires_position(mode) and not self.ekf_ok:
            why = f"Mode change to {mode_name(mode)} failed: requires position"
            return False, [(None, text(SEVERITY_WARNING, why))]
        return True, self._set_mode(mode)

    def prearm_failures(self) -> list[str]:
        """The "Arm: ..." texts an arming attempt would get now, in the measured order (empty: it arms).

        Sensor and attitude checks apply in every mode; home and the position estimate only
        in the modes that need a position (measured: STABILIZE arms before the EKF uses GPS,
        GUIDED gets "Arm: Need Position Estimate" until it does). A mode that cannot be armed
        in (RTL, LAND) is refused once the checks pass.
        """
        tm = self.cfg.timing
        t = self.t
        fails = []
        if t < tm.accel_s:
            fails.append("Arm: Accels inconsistent")
        elif t < tm.gyro_s:
            fails.append("Arm: Gyros inconsistent")
        if t < tm.attitude_s:
            fails.append("Arm: EKF attitude is bad")
        if t < tm.ahrs_s:
            fails.append("Arm: AHRS: not using configured AHRS type")
        if requires_position(self.mode):
            if not self.home_set:
                fails.append("Arm: AHRS: waiting for home")
            elif not self.ekf_ok:
                fails.append("Arm: Need Position Estimate")
        if not fails and self.mode not in ARMABLE_MODES:
            fails.append("Arm: Mode not armable")
        return fails

    def _arm(self, force: bool) -> tuple[int, list[Out]]:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        fails = [] if force else self.prearm_failures()
        if fails:
            return mavlink.MAV_RESULT_FAILED, [(None, text(SEVERITY_CRITICAL, f)) for f in fails]
        self.armed = True
        self.landed_since = self.t
        self.armed_t = self.t
        self.touchdown_t = None
        out: list[Out] = [(None, text(SEVERITY_INFO, "Arming motors"))]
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
        return [(None, text(SEVERITY_INFO, "Disarming motors"))]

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
                return [(None, text(SEVERITY_CRITICAL, "GCS Failsafe Cleared"))]  # the mode stays (measured)
        return []

    def _ack(self, link: int, msg: Any, command: int, result: int) -> list[Out]:
        self.counters["acks"] += 1
        ack = mavlink.MAVLink_command_ack_message(command=command, result=result, progress=0, result_param2=0,
                                                  target_system=msg.get_srcSystem(),
                                                  target_component=msg.get_srcComponent())
        return [(link, ack)]

    def _set_target(self, target: np.ndarray) -> list[Out]:
        t = self._fenced(target)
        out: list[Out] = []
        if not np.allclose(t, target) and self.t >= self.fence_warned_t + 5.0:
            self.fence_warned_t = self.t
            out.append((None, text(SEVERITY_WARNING, "Fence: target outside the AOI, stopping at the fence")))
        self.target = t
        self.vel_cmd = None
        self.hold = None
        if not self.landed:
            self.taking_off = False
        self.counters["targets"] += 1
        return out

    def _set_velocity(self, v: np.ndarray) -> None:
        self.vel_cmd = v
        self.vel_cmd_t = self.t
        self.target = None
        self.hold = None
