"""Parameters (sim.autopilot.params): read by name and index, list, set."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from .helpers import Gcs, fly_ready, make, only, target_global  # noqa: E402


def test_parameters_read_list_set() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(0.1)
    (pv,) = only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1)), "PARAM_VALUE")
    assert (pv.param_value, pv.param_type, pv.param_index) == (400.0, 9, 65535)  # the scenario's 4 m/s
    assert only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)), "PARAM_VALUE") == []
    allp = only(g.send(mavlink.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    assert [p.param_index for p in allp] == list(range(len(ap.params)))
    assert all(p.param_count == len(ap.params) for p in allp)
    (one,) = only(g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 3)), "PARAM_VALUE")
    assert one.param_index == 3 and one.param_id == allp[3].param_id
    (pv,) = only(g.send(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 200.0, 9)), "PARAM_VALUE")
    assert pv.param_value == 200.0
    (pv,) = only(g.send(mavlink.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1.7, 2)), "PARAM_VALUE")
    assert pv.param_value == 2.0  # an INT8 parameter
    fly = fly_ready(ap)
    target_global(fly, 80.0, 50.0, 20.0)
    fly.run(8.0)
    assert ap.copter.speed_xy <= 2.0 + 1e-6
