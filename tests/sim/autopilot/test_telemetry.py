"""Telemetry (sim.autopilot.telemetry): nothing unasked, the boot timeline of the streams, legacy groups."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.autopilot import (  # noqa: E402
    BootTiming,
)

from .helpers import Gcs, make  # noqa: E402


# --------------------------------------------------------------------------- boot and streams
def test_nothing_streams_until_requested() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(35.0)
    assert g.types() <= {"HEARTBEAT", "STATUSTEXT", "PARAM_VALUE", "TIMESYNC", "GPS_GLOBAL_ORIGIN"}
    hbs = [t for t, m in g.log if m.get_type() == "HEARTBEAT"]
    assert len(hbs) == 36 and np.allclose(np.diff(hbs), 1.0, atol=0.06)
    assert len([1 for _, m in g.log if m.get_type() == "TIMESYNC"]) == 3  # every 10 s, tc1 0
    (pv,) = [m for _, m in g.log if m.get_type() == "PARAM_VALUE"]
    assert pv.param_id == "STAT_RUNTIME" and pv.param_index == 65535


def test_boot_timeline_sitl_profile() -> None:
    ap = make(timing=BootTiming.sitl())
    g = Gcs(ap)
    for mid in (33, 242, 32):
        assert g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 200_000) == 0
    assert [m.get_type() for m in g.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 242)] == ["COMMAND_ACK"]  # nothing yet
    g.run(45.0)
    gpi = [(t, m) for t, m in g.log if m.get_type() == "GLOBAL_POSITION_INT"]
    assert all(m.lat == 0 and m.lon == 0 for t, m in gpi if t < 9.95)
    assert all(m.lat != 0 for t, m in gpi if t > 10.05)
    assert min(t for t, m in g.log if m.get_type() == "HOME_POSITION") == pytest.approx(20.0, abs=0.06)
    assert min(t for t, m in g.log if m.get_type() == "LOCAL_POSITION_NED") == pytest.approx(41.8, abs=0.06)
    n = len([1 for t, m in gpi if 30 <= t < 40])
    assert n == pytest.approx(50, abs=1)  # 5 Hz


def test_request_data_stream_legacy_groups() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(2.5)
    g.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1))
    g.run(2.0)
    n = len([1 for t, m in g.log if t > 2.5 and m.get_type() == "GLOBAL_POSITION_INT"])
    assert n == pytest.approx(8, abs=1) and "LOCAL_POSITION_NED" in g.types(2.5)
    g.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0))
    g.run(2.0)
    assert "GLOBAL_POSITION_INT" not in g.types(g.t - 1.9)


def test_timesync_reply_and_autopilot_version() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(1.0)
    (ts,) = g.send(mavlink.MAVLink_timesync_message(0, 12345))
    assert ts.ts1 == 12345 and ts.tc1 == pytest.approx(1.0e9, rel=0.01)
    got = g.cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
    assert [m.get_type() for m in got] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    got = g.cmd(mavlink.MAV_CMD_DO_SEND_BANNER)
    assert got[0].text.startswith("ArduCopter V4.7.0-dev") and got[-1].get_type() == "COMMAND_ACK"
