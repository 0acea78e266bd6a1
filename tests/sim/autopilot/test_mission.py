"""The mission protocol (sim.autopilot.mission): an empty mission, uploads stored."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from .helpers import FRAME, Gcs, make  # noqa: E402


def test_mission_protocol_empty_mission() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(1.5)
    (c,) = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert c.get_type() == "MISSION_COUNT" and c.count == 1  # item 0 is home, as ArduPilot keeps it
    (it,) = g.send(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0))
    assert it.get_type() == "MISSION_ITEM_INT" and (it.x, it.y) == tuple(FRAME.aoi_to_latlon_e7(30.0, 50.0))
    (bad,) = g.send(mavlink.MAVLink_mission_request_int_message(1, 1, 5, 0))
    assert bad.get_type() == "MISSION_ACK" and bad.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    (c,) = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, 1))
    assert c.count == 0  # no fence items
    (a,) = g.send(mavlink.MAVLink_mission_count_message(1, 1, 0, 0))
    assert a.get_type() == "MISSION_ACK" and a.type == 0
    (r,) = g.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0
    item = [0, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0]
    (r,) = g.send(mavlink.MAVLink_mission_item_int_message(1, 1, *item[2:]))
    assert r.seq == 1
    item[2] = 1
    (a,) = g.send(mavlink.MAVLink_mission_item_int_message(1, 1, *item[2:]))
    assert a.get_type() == "MISSION_ACK" and a.type == 0 and len(ap.mission) == 1
    (a,) = g.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert a.type == 0 and ap.mission == []
