"""Telemetry: every message the vehicle can send, the streams a link asked for, TIMESYNC."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.vehicle import GRAVITY_MPS2

if TYPE_CHECKING:
    from sim.autopilot.vehicle import Out
    from sim.autopilot.vehicle import Vehicle as _Base
else:
    _Base = object

FLIGHT_SW_VERSION = 0x04070000
CAPABILITIES = 0xFBEF & ~0x20
FLIGHT_CUSTOM_VERSION = list(b"mttsim01")
BANNER = ("ArduCopter V4.7.0-dev (mttsim01)", "sim.autopilot point-mass copter", "Frame: QUAD/PLUS")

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


class TelemetryService(_Base):
    """Message builders, SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM streams per link, TIMESYNC."""

    #: the personality's identity on the wire (ArduCopter here; :mod:`sim.autopilot.rover`, :mod:`.px4`)
    CAPABILITIES: int = CAPABILITIES
    FLIGHT_SW_VERSION: int = FLIGHT_SW_VERSION
    BANNER: tuple[str, ...] = BANNER
    STREAMABLE: frozenset[int] = frozenset(STREAMABLE)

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
            capabilities=self.CAPABILITIES, flight_sw_version=self.FLIGHT_SW_VERSION, middleware_sw_version=0,
            os_sw_version=0,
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

    # ------------------------------------------------------------------ streams
    def next_due(self) -> float:
        """Boot-clock time of the next output due, streams included."""
        t = [super().next_due()]
        for ls in self.links.values():
            t.extend(ls.next_t.values())
        return min(t)

    def advance(self, t: float) -> list[Out]:
        """The vehicle's timers up to boot time ``t``, then every stream due."""
        out = super().advance(t)
        t = self.t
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

    def _set_interval(self, link: int, msg_id: int, interval_us: float) -> int:
        ls = self.links.get(link)
        if ls is None:
            return int(mavlink.MAV_RESULT_FAILED)
        if msg_id not in self.STREAMABLE:
            return int(mavlink.MAV_RESULT_FAILED)
        if interval_us < 0:
            ls.intervals.pop(msg_id, None)
            ls.next_t.pop(msg_id, None)
            return int(mavlink.MAV_RESULT_ACCEPTED)
        interval = 1.0 if interval_us == 0 else max(interval_us * 1e-6, 0.002)
        ls.intervals[msg_id] = interval
        ls.next_t[msg_id] = self.t  # flows at once (measured for GLOBAL_POSITION_INT)
        return int(mavlink.MAV_RESULT_ACCEPTED)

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

    def _on_timesync(self, link: int, msg: Any) -> list[Out]:
        if msg.tc1 != 0:
            return []
        return [(link, mavlink.MAVLink_timesync_message(tc1=int(self.t * 1e9), ts1=msg.ts1))]

    # mission protocol (home is item 0, as ArduPilot keeps it; no AUTO flight)
