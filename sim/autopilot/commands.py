"""Commands: COMMAND_LONG / COMMAND_INT (one ACK each), SET_MODE, GUIDED position and velocity targets."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.ardupilot import LAND, RTL
from sim.autopilot.telemetry import REQUESTABLE
from sim.autopilot.vehicle import FORCE_ARM_MAGIC, SEVERITY_CRITICAL, SEVERITY_INFO, text

if TYPE_CHECKING:
    from sim.autopilot.telemetry import TelemetryService as _Base
    from sim.autopilot.vehicle import Out
else:
    _Base = object


class CommandService(_Base):
    """Every COMMAND_LONG / COMMAND_INT gets exactly one COMMAND_ACK (measured); SET_MODE and targets none."""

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
            before += [(link, text(SEVERITY_INFO, line)) for line in self.BANNER]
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
                    after.append((None, text(SEVERITY_CRITICAL, "Disarm: vehicle is flying")))
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if self.armed and self.mode == self.GUIDED_MODE and self.landed and self.spool_until is None:
                self.takeoff_alt = max(float(p[6]), 1.0)
                self.taking_off = True
                self.target = None
                self.vel_cmd = None
                self.hold = None
                # the motors spin up from arming (spool_s); a takeoff adds takeoff_spool_s (both measured)
                tm = self.cfg.timing
                self.spool_until = max(self.t + tm.takeoff_spool_s, self.armed_t + tm.spool_s)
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

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> tuple[int, list[Out]]:
        M = mavlink
        out: list[Out] = []
        if self.mode != self.GUIDED_MODE:
            if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_DENIED, out
            ok, msgs = self.mode_change(self.GUIDED_MODE)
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
        if not self._for_us(msg) or self.mode != self.GUIDED_MODE:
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
        if not self._for_us(msg) or self.mode != self.GUIDED_MODE:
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
