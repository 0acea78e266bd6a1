"""Commands (sim.autopilot.commands): SET_MODE never ACKed, exactly one ACK per COMMAND_LONG."""

from __future__ import annotations

import os

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.autopilot import (  # noqa: E402
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
)

from .helpers import Gcs, make  # noqa: E402


def test_modes_set_mode_is_never_acked() -> None:
    ap = make()
    g = Gcs(ap)
    g.run(0.1)
    got = g.send(mavlink.MAVLink_set_mode_message(1, 1, GUIDED))
    assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].custom_mode == GUIDED and got[0].base_mode == 89
    got = g.send(mavlink.MAVLink_set_mode_message(1, 1, 99))
    assert [(m.get_type(), m.text) for m in got] == [("STATUSTEXT", "No such mode 99")]
    got = g.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 99)
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "STATUSTEXT"] and got[0].result == 4
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 2) == 4  # ALT_HOLD: a real mode, not simulated
    assert "not simulated" in g.texts()[-1]
    for mode in (STABILIZE, LOITER, RTL, LAND, GUIDED):  # disarmed: every mode accepted (measured)
        assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, mode) == 0 and ap.mode == mode


@settings(max_examples=150, deadline=None)
@given(cmds=st.lists(st.tuples(
    st.sampled_from([16, 20, 21, 22, 31999, 176, 178, 192, 400, 410, 511, 512, 519, 520, 42428, 0, 65535]),
    st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=7, max_size=7)), min_size=1, max_size=25),
    t0=st.floats(0.0, 5.0))
def test_every_command_long_gets_exactly_one_ack(cmds, t0: float) -> None:
    ap = make()
    g = Gcs(ap)
    g.run(t0, dt=0.25)
    for command, params in cmds:
        got = g.cmd(command, *params, dt=0.01)
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        assert acks[0].result in (0, 1, 2, 3, 4) and acks[0].target_component == 191
