"""The mission protocol for a stored mission (home is item 0, as ArduPilot keeps it; no AUTO flight)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from sim.autopilot.vehicle import Out
    from sim.autopilot.vehicle import Vehicle as _Base
else:
    _Base = object


class MissionService(_Base):
    """MISSION_REQUEST_LIST / _REQUEST_INT / _CLEAR_ALL / _COUNT / _ITEM_INT: uploads stored, never flown."""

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
